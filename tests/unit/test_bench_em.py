"""The EM benchmark's references compute what ImitationEM computes, and the runner works.

These check correctness of the benchmark (its naive reference and its pgmpy set-up), never speed.
"""

import json
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from benchmarks.bench_em import MODELS, Budget, NaiveEM, pgmpy_fit, simulate
from imitation_ros.domain.gridmap import flagworld
from imitation_ros.domain.mdp import FlagWorldMDP
from imitation_ros.learning.em import ImitationEM
from support import REPO as ROOT

AGREE = 1e-9


@pytest.fixture(scope="module")
def mdp():
    return FlagWorldMDP(flagworld())


@pytest.fixture(scope="module")
def history(mdp):
    return simulate(mdp, 400, seed=3)


def fit_both(mdp, data, model, n_iter, tau_prior, pi_prior, seed):
    """ImitationEM after ``n_iter`` iterations, and the naive reference from its theta_0."""
    factoring = mdp.factoring() if model == "factored" else None
    stats = data.counts(mdp.n_states, mdp.n_actions)

    def estimator(iterations):
        return ImitationEM(mdp.n_states, mdp.n_actions, factoring=factoring, n_iter=iterations,
                           tol=0.0, tau_prior=tau_prior, pi_prior=pi_prior, random_state=seed)

    initial, ours = estimator(0).fit(stats), estimator(n_iter).fit(stats)
    naive = NaiveEM(data, mdp.n_states, mdp.n_actions, tau_prior, pi_prior,
                    None if factoring is None else factoring.location_of_state)
    return ours, naive, initial.pi_, initial.tau_.dense()


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(model=st.sampled_from(MODELS), n_steps=st.integers(20, 400),
       mentor_only=st.booleans(), tau_prior=st.sampled_from([0.0, 1e-3, 0.5]),
       pi_prior=st.sampled_from([0.0, 1e-2, 1.0]), seed=st.integers(0, 2**31))
def test_naive_reference_agrees_with_imitation_em(mdp, history, model, n_steps, mentor_only,
                                                  tau_prior, pi_prior, seed):
    data = history.prefix(n_steps)
    data = data.mentor_only() if mentor_only else data
    ours, naive, pi0, tau0 = fit_both(mdp, data, model, 8, tau_prior, pi_prior, seed)
    pi, tau, log_likelihood = naive.fit(pi0, tau0, ours.n_iter_)
    assert np.max(np.abs(pi - ours.pi_)) <= AGREE
    assert np.max(np.abs(tau - ours.tau_.dense())) <= AGREE
    assert abs(log_likelihood - ours.log_likelihood_) <= AGREE


def test_the_agreement_check_sees_one_iteration_of_difference(mdp, history):
    ours, naive, pi0, tau0 = fit_both(mdp, history, "unfactored", 8, 1e-3, 1e-2, seed=0)
    assert ours.n_iter_ == 8
    pi, tau, log_likelihood = naive.fit(pi0, tau0, ours.n_iter_ - 1)
    assert max(np.max(np.abs(pi - ours.pi_)), np.max(np.abs(tau - ours.tau_.dense()))) > 1e-6
    assert abs(log_likelihood - ours.log_likelihood_) > 1e-6


def test_pgmpy_runs_the_same_em_from_the_same_start(mdp, history):
    data = history.prefix(300).mentor_only()
    ours, naive, pi0, tau0 = fit_both(mdp, data, "unfactored", 3, 0.01, 0.01, seed=1)
    _, pi, tau, iterations = pgmpy_fit(data, pi0, tau0, ours.n_iter_, pseudo_count=0.01)
    assert iterations == ours.n_iter_ == 3
    assert np.max(np.abs(pi - ours.pi_)) <= AGREE
    assert np.max(np.abs(tau - ours.tau_.dense())) <= AGREE
    assert abs(naive.e_step(pi, tau)[1] - ours.log_likelihood_) <= AGREE
    assert np.max(np.abs(pi - pi0)) > 1e-3      # EM moved: the agreement is not trivial


def test_budget_skips_the_naive_reference_only_where_predicted_over_it():
    budget = Budget(10.0)
    assert budget.skip_reason("naive", 100) is None          # nothing measured yet
    budget.record("naive", 100, 2.0)
    assert budget.skip_reason("naive", 500) is None          # predicted 10 s
    assert "predicted 20 s" in budget.skip_reason("naive", 1000)
    unlimited = Budget(None)
    unlimited.record("naive", 1, 100.0)
    assert unlimited.skip_reason("naive", 10**6) is None


def run_benchmarks(*args):
    return subprocess.run([sys.executable, "-m", "benchmarks", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=240)


def test_quick_em_benchmark_runs_and_merges_its_results(tmp_path):
    output = tmp_path / "results.json"
    output.write_text(json.dumps({"other": {"kept": True}}))
    done = run_benchmarks("--quick", "--only", "em", "--output", str(output))
    assert done.returncode == 0, done.stderr
    assert "pgmpy/ours" in done.stdout and "naive/ours" in done.stdout
    results = json.loads(output.read_text())
    assert results["other"] == {"kept": True}
    em = results["em"]
    assert [row["T"] for row in em["rows"]] == em["config"]["sizes"] == [1000, 10000]
    for row in em["rows"]:
        for model in MODELS:
            assert row["models"][model]["naive"]["max_abs_param_diff"] <= AGREE
        assert row["pgmpy"]["max_abs_param_diff"] <= AGREE
        assert row["pgmpy"]["pgmpy_iterations"] == row["pgmpy"]["iterations"]
    assert em["wall_seconds"] > 0


def test_unknown_benchmark_area_is_a_one_line_error(tmp_path):
    done = run_benchmarks("--only", "em,nope", "--output", str(tmp_path / "r.json"))
    assert done.returncode == 2
    assert "unknown benchmark area nope" in done.stderr
    assert "Traceback" not in done.stderr
    assert not (tmp_path / "r.json").exists()
