"""Bayesian Q-learning's normal-gamma algebra against direct numerical computation."""

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy import integrate, stats

from imitation_ros.baselines.bayesian_q import (
    expected_excess,
    expected_shortfall,
    mixture_update,
    moment_update,
    myopic_vpi,
    project_mixture,
    return_moments,
)

finite = dict(allow_nan=False, allow_infinity=False)


def ng_logpdf(mu, tau, mu0, lam, alpha, beta):
    return stats.gamma.logpdf(tau, alpha, scale=1 / beta) + \
        stats.norm.logpdf(mu, mu0, 1 / np.sqrt(lam * tau))


def mean_marginal(mu0, lam, alpha, beta):
    return stats.t(2 * alpha, loc=mu0, scale=np.sqrt(beta / (lam * alpha)))


def predictive(mu0, lam, alpha, beta):
    return stats.t(2 * alpha, loc=mu0, scale=np.sqrt(beta * (lam + 1) / (lam * alpha)))


def upper_partial_moment(df, c):
    """E[(T - c)^+] for T ~ Student t(df), by quadrature over [c, inf) cut at the peak 0 and at
    +-1, +-2, +-4, ... out past |c|.

    A single quadrature over [c, inf) samples too coarsely to see the bulk (width 1 at 0) when
    c is far from it, and returns about 0. Cut like this, no finite piece is longer than its
    distance from the peak plus one, so every piece is resolved whatever c is.
    """
    reach = 2.0 ** np.arange(np.ceil(np.log2(abs(c) + 1)) + 1)
    edges = [c, *sorted(x for x in np.concatenate([-reach, [0.0], reach]) if x > c)]

    def integrand(z):
        return (z - c) * stats.t.pdf(z, df)
    return sum(integrate.quad(integrand, lo, hi)[0]
               for lo, hi in zip(edges, [*edges[1:], np.inf]))


@settings(max_examples=15, deadline=None)
@given(loc=st.floats(-5, 5, **finite), scale=st.floats(0.05, 5, **finite),
       df=st.floats(2.2, 40, **finite), threshold=st.floats(-8, 8, **finite))
@example(loc=2.875, scale=0.0508, df=15.0, threshold=-2.0)   # a narrow peak far from c
def test_expected_gains_match_quadrature(loc, scale, df, threshold):
    # in the standardized variable; the shortfall below c is the excess over -c (t is symmetric)
    c = (threshold - loc) / scale
    excess, shortfall = scale * upper_partial_moment(df, c), scale * upper_partial_moment(df, -c)
    assert expected_excess(loc, scale, df, threshold) == pytest.approx(excess, abs=1e-6, rel=1e-5)
    assert expected_shortfall(loc, scale, df, threshold) == pytest.approx(shortfall, abs=1e-6,
                                                                          rel=1e-5)


def test_myopic_vpi_matches_its_definition():
    mu0 = np.array([1.0, 1.3, 0.2, 1.25])
    lam = np.array([2.0, 5.0, 1.0, 0.5])
    alpha = np.array([1.5, 3.0, 1.2, 2.0])
    beta = np.array([1.0, 0.5, 2.0, 0.7])
    vpi = myopic_vpi(mu0, lam, alpha, beta)
    best, second = 1, 3
    for a in range(4):
        dist = mean_marginal(mu0[a], lam[a], alpha[a], beta[a])
        if a == best:
            gain = lambda x: max(mu0[second] - x, 0.0)           # noqa: E731
        else:
            gain = lambda x: max(x - mu0[best], 0.0)             # noqa: E731
        kink = mu0[second] if a == best else mu0[best]
        direct = sum(integrate.quad(lambda x: gain(x) * dist.pdf(x), lo, hi, limit=200)[0]
                     for lo, hi in ((-np.inf, kink), (kink, np.inf)))
        assert vpi[a] == pytest.approx(direct, rel=1e-5, abs=1e-8)


def test_return_moments_are_those_of_the_predictive():
    params = (0.7, 3.0, 2.5, 1.2)
    e_r, e_r2 = return_moments(*params)
    dist = predictive(*params)
    assert e_r == pytest.approx(dist.mean())
    assert e_r2 == pytest.approx(dist.var() + dist.mean() ** 2)


def test_moment_update_is_prior_times_expected_likelihood():
    """log NG'(mu, tau) - [log NG(mu, tau) + E_y log N(y; mu, 1/tau)] is the same constant on a
    grid, where y = r + gamma x, x from a next state's predictive, integrated numerically."""
    prior, nxt, r, gamma = (0.5, 2.0, 1.8, 0.9), (2.0, 4.0, 3.0, 1.5), 1.0, 0.95
    x_dist = predictive(*nxt)
    m1 = integrate.quad(lambda x: (r + gamma * x) * x_dist.pdf(x), -np.inf, np.inf)[0]
    m2 = integrate.quad(lambda x: (r + gamma * x) ** 2 * x_dist.pdf(x), -np.inf, np.inf)[0]
    updated = moment_update(*prior, m1, m2)
    differences = []
    for mu in (-1.0, 0.5, 2.0, 3.5):
        for tau in (0.2, 0.8, 2.0):
            expected_ll = integrate.quad(
                lambda x: stats.norm.logpdf(r + gamma * x, mu, 1 / np.sqrt(tau)) * x_dist.pdf(x),
                -np.inf, np.inf)[0]
            differences.append(ng_logpdf(mu, tau, *updated) - ng_logpdf(mu, tau, *prior)
                               - expected_ll)
    assert np.ptp(differences) < 1e-6


def test_exact_observation_is_the_conjugate_posterior():
    """With a known return (m2 = m1^2) the moment update is Bayes' rule, checked on a grid."""
    prior, y = (0.0, 1.5, 2.0, 1.0), 1.7
    updated = moment_update(*prior, y, y * y)
    mus, taus = np.meshgrid(np.linspace(-2, 4, 7), np.linspace(0.1, 3, 6))
    log_post = ng_logpdf(mus, taus, *prior) + stats.norm.logpdf(y, mus, 1 / np.sqrt(taus))
    assert np.ptp(ng_logpdf(mus, taus, *updated) - log_post) < 1e-9


def _mixture_statistics_by_quadrature(prior, r, gamma, nxt):
    """E[tau], E[log tau], E[tau mu], E[tau mu^2] of the mixture over x (continuous)."""
    from scipy import special
    x_dist = predictive(*nxt)

    def stat(f):
        return integrate.quad(lambda x: f(*moment_update(*prior, r + gamma * x,
                                                         (r + gamma * x) ** 2)) * x_dist.pdf(x),
                              -np.inf, np.inf, limit=200)[0]
    return (stat(lambda m, l, a, b: a / b), stat(lambda m, l, a, b: special.digamma(a) - np.log(b)),
            stat(lambda m, l, a, b: a / b * m), stat(lambda m, l, a, b: 1 / l + a / b * m * m))


def _statistics(mu0, lam, alpha, beta):
    from scipy import special
    return (alpha / beta, special.digamma(alpha) - np.log(beta), alpha / beta * mu0,
            1 / lam + alpha / beta * mu0 ** 2)


def test_mixture_update_matches_numerical_integration():
    prior, nxt, r, gamma = (0.5, 2.0, 1.8, 0.9), (2.0, 4.0, 3.0, 1.5), 1.0, 0.95
    direct = _mixture_statistics_by_quadrature(prior, r, gamma, nxt)
    fine = mixture_update(*prior, r, gamma, nxt, n_points=400)
    assert np.allclose(_statistics(*fine), direct, rtol=2e-3)
    default = mixture_update(*prior, r, gamma, nxt)            # 16 quantiles, as the agent uses
    assert np.allclose(_statistics(*default), direct, rtol=3e-2)


@settings(max_examples=15, deadline=None)
@given(mu0=st.floats(-5, 5, **finite), lam=st.floats(0.1, 20, **finite),
       alpha=st.floats(1.1, 30, **finite), beta=st.floats(0.05, 10, **finite))
def test_projecting_one_component_is_the_identity(mu0, lam, alpha, beta):
    one = [np.array([v]) for v in (mu0, lam, alpha, beta)]
    assert np.allclose(project_mixture(*one), (mu0, lam, alpha, beta), rtol=1e-6)
