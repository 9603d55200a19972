"""Bayesian Q-learning (Dearden, Friedman & Russell, AAAI 1998).

Each (s, a) keeps a normal-gamma posterior NG(mu0, lam, alpha, beta) over the mean ``mu`` and
precision ``tau`` of its discounted return R(s, a): tau ~ Gamma(alpha, rate=beta) and
mu | tau ~ Normal(mu0, 1 / (lam * tau)). The marginal of ``mu`` is a Student t with ``2 alpha``
degrees of freedom, location ``mu0`` and scale ``sqrt(beta / (lam * alpha))``; the predictive of
R itself is a t with the same degrees of freedom and scale ``sqrt(beta (lam + 1) / (lam alpha))``.

After a step (s, a, r, s') the return sample is ``r + gamma R(s', b)`` with ``b`` the action of
highest posterior mean in s'. It is uncertain, so the paper offers two updates:

* moment updating: treat the sample as one observation with the first two moments of
  ``r + gamma R(s', b)`` (:func:`moment_update`);
* mixture updating: the posterior is the mixture over the possible values x of R(s', b) of the
  exact one-observation posteriors; we project it back onto a normal-gamma by matching the
  expected sufficient statistics (tau, log tau, tau mu, tau mu^2), which is the KL projection,
  with the mixture integral taken on ``n_points`` equal-probability quantiles of the predictive
  (:func:`mixture_update`).

And two ways to act: Q-value sampling (draw mu for each action, take the best) or myopic value
of perfect information (take the best ``E[mu] + VPI``, :func:`myopic_vpi`).
"""

from __future__ import annotations

import numpy as np
from scipy import special

from imitation_ros.baselines.agent import Agent

SELECTIONS = ("sampling", "vpi")
UPDATES = ("moment", "mixture")


# -- normal-gamma algebra (arrays broadcast) --------------------------------------------------
def mean_scale(lam, alpha, beta):
    """Scale of the Student-t marginal of mu (2 alpha degrees of freedom)."""
    return np.sqrt(beta / (lam * alpha))


def return_moments(mu0, lam, alpha, beta):
    """E[R] and E[R^2] of the return under the posterior predictive (needs alpha > 1)."""
    variance = beta * (lam + 1) / (lam * (alpha - 1))
    return mu0, variance + mu0 ** 2


def moment_update(mu0, lam, alpha, beta, m1, m2):
    """The posterior after one return sample known only by its moments E[y] = m1, E[y^2] = m2."""
    new_mu0 = (lam * mu0 + m1) / (lam + 1)
    new_beta = beta + 0.5 * (m2 - m1 ** 2) + lam * (m1 - mu0) ** 2 / (2 * (lam + 1))
    return new_mu0, lam + 1, alpha + 0.5, new_beta


def _solve_gamma_shape(c):
    """alpha with log(alpha) - digamma(alpha) = c (> 0): Minka's start, then Newton steps."""
    c = np.asarray(c, dtype=float)
    alpha = (3 - c + np.sqrt((c - 3) ** 2 + 24 * c)) / (12 * c)
    for _ in range(6):
        f = np.log(alpha) - special.digamma(alpha) - c
        alpha = np.maximum(alpha - f / (1 / alpha - special.polygamma(1, alpha)), alpha / 10)
    return alpha


def project_mixture(mu0s, lams, alphas, betas, weights=None):
    """The normal-gamma closest in KL to a mixture of normal-gammas (components on the last axis):
    the one with the mixture's E[tau], E[log tau], E[tau mu] and E[tau mu^2]."""
    w = np.full(np.shape(mu0s)[-1], 1.0 / np.shape(mu0s)[-1]) if weights is None else weights
    e_tau = np.sum(w * alphas / betas, axis=-1)
    e_log_tau = np.sum(w * (special.digamma(alphas) - np.log(betas)), axis=-1)
    e_tau_mu = np.sum(w * alphas / betas * mu0s, axis=-1)
    e_tau_mu2 = np.sum(w * (1 / lams + alphas / betas * mu0s ** 2), axis=-1)
    gap = np.maximum(np.log(e_tau) - e_log_tau, 1e-12)    # >= 0 by Jensen
    alpha = _solve_gamma_shape(gap)
    mu0 = e_tau_mu / e_tau
    lam = 1 / np.maximum(e_tau_mu2 - e_tau_mu ** 2 / e_tau, 1e-300)
    return mu0, lam, alpha, alpha / e_tau


def exact_update(mu0, lam, alpha, beta, y):
    """The conjugate posterior after observing the return ``y`` exactly."""
    return moment_update(mu0, lam, alpha, beta, y, y * y)


def return_quantiles(mu0, lam, alpha, beta, n_points: int):
    """``n_points`` equal-probability quantiles of the return's posterior predictive."""
    p = (np.arange(n_points) + 0.5) / n_points
    scale = np.sqrt(beta * (lam + 1) / (lam * alpha))
    return mu0 + scale * special.stdtrit(2 * alpha, p)


def mixture_update(mu0, lam, alpha, beta, reward, gamma, next_params, n_points: int = 16):
    """Mixture updating: the exact posterior for each of ``n_points`` quantiles x of R(s', b),
    sample ``reward + gamma x``, averaged as a mixture and projected onto a normal-gamma."""
    x = return_quantiles(*next_params, n_points)
    return project_mixture(*exact_update(mu0, lam, alpha, beta, reward + gamma * x))


def expected_excess(loc, scale, df, threshold):
    """E[(X - threshold)^+] for X = loc + scale * T, T ~ Student t(df), df > 1."""
    z = (threshold - loc) / scale
    return scale * ((df + z * z) / (df - 1) * _t_pdf(z, df) - z * special.stdtr(df, -z))


def expected_shortfall(loc, scale, df, threshold):
    """E[(threshold - X)^+] for X = loc + scale * T, T ~ Student t(df), df > 1."""
    z = (threshold - loc) / scale
    return scale * ((df + z * z) / (df - 1) * _t_pdf(z, df) + z * special.stdtr(df, z))


def _t_pdf(z, df):
    log_norm = special.gammaln((df + 1) / 2) - special.gammaln(df / 2) - 0.5 * np.log(df * np.pi)
    return np.exp(log_norm - (df + 1) / 2 * np.log1p(z * z / df))


def myopic_vpi(mu0, lam, alpha, beta):
    """Myopic value of perfect information of each action of one state (1-D arrays over A).

    For the best action a1 (highest E[mu]) learning mu_a1 gains ``E[(E[mu_a2] - mu_a1)^+]`` with
    a2 the second best; for any other action it gains ``E[(mu_a - E[mu_a1])^+]``.
    """
    order = np.argsort(-mu0, kind="stable")
    best, second = order[0], order[1]
    scale, df = mean_scale(lam, alpha, beta), 2 * alpha
    vpi = expected_excess(mu0, scale, df, mu0[best])
    vpi[best] = expected_shortfall(mu0[best], scale[best], df[best], mu0[second])
    return vpi


class BayesianQLearning(Agent):
    """[bayes_qs_mom, bayes_qs_mix, bayes_vpi_mom, bayes_vpi_mix] Bayesian Q-learning.

    ``selection`` is ``"sampling"`` (Q-value sampling) or ``"vpi"`` (myopic VPI); ``update`` is
    ``"moment"`` or ``"mixture"``. Every (s, a) starts from the prior NG(prior_mu0, prior_lambda,
    prior_alpha, prior_beta) (prior_alpha > 1 so that return variances exist).
    """

    def __init__(self, n_states, n_actions, gamma, rng, selection: str = "vpi",
                 update: str = "moment", prior_mu0: float = 0.0, prior_lambda: float = 0.1,
                 prior_alpha: float = 1.1, prior_beta: float = 1.0, n_points: int = 16):
        super().__init__(n_states, n_actions, gamma, rng)
        if selection not in SELECTIONS or update not in UPDATES:
            raise ValueError(f"selection must be one of {SELECTIONS} and update one of {UPDATES}")
        if prior_lambda <= 0 or prior_alpha <= 1 or prior_beta <= 0 or n_points < 2:
            raise ValueError("need prior_lambda > 0, prior_alpha > 1, prior_beta > 0, "
                             "n_points >= 2")
        self.selection, self.update = selection, update
        self.prior = (prior_mu0, prior_lambda, prior_alpha, prior_beta)
        self.n_points = n_points
        shape = (n_states, n_actions)
        self.mu0, self.lam, self.alpha, self.beta = (np.full(shape, float(v)) for v in self.prior)
        self.method_id = f"bayes_{'qs' if selection == 'sampling' else 'vpi'}_" \
                         f"{'mom' if update == 'moment' else 'mix'}"

    @property
    def hyperparameters(self) -> dict:
        mu0, lam, alpha, beta = self.prior
        return {"selection": self.selection, "update": self.update, "prior_mu0": mu0,
                "prior_lambda": lam, "prior_alpha": alpha, "prior_beta": beta,
                **({"n_points": self.n_points} if self.update == "mixture" else {})}

    def params(self, state):
        return self.mu0[state], self.lam[state], self.alpha[state], self.beta[state]

    def act(self, state):
        mu0, lam, alpha, beta = self.params(state)
        if self.selection == "sampling":
            draws = mu0 + mean_scale(lam, alpha, beta) * self.rng.standard_t(2 * alpha)
            return self.argmax(draws)
        return self.argmax(mu0 + myopic_vpi(mu0, lam, alpha, beta))

    def observe(self, state, action, reward, next_state):
        super().observe(state, action, reward, next_state)
        b = int(np.argmax(self.mu0[next_state]))
        nxt = tuple(p[next_state, b] for p in (self.mu0, self.lam, self.alpha, self.beta))
        here = tuple(p[state, action] for p in (self.mu0, self.lam, self.alpha, self.beta))
        if self.update == "moment":
            e_r, e_r2 = return_moments(*nxt)
            m1 = reward + self.gamma * e_r
            m2 = reward ** 2 + 2 * self.gamma * reward * e_r + self.gamma ** 2 * e_r2
            new = moment_update(*here, m1, m2)
        else:
            new = mixture_update(*here, reward, self.gamma, nxt, self.n_points)
        for table, value in zip((self.mu0, self.lam, self.alpha, self.beta), new):
            table[state, action] = value

    def greedy_actions(self):
        return np.argmax(self.mu0, axis=1)
