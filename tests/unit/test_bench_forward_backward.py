"""The forward-backward benchmark's references compute what ours computes, and it runs (never
speed)."""

import numpy as np

from benchmarks.bench_em import simulate
from benchmarks.bench_forward_backward import (
    AGREE,
    chain_matrix,
    dense_forward_backward,
    emission_matrix,
    hmmlearn_model,
    observed,
)
from imitation_ros.domain.gridmap import parse_map
from imitation_ros.domain.mdp import FlagWorldMDP
from imitation_ros.domain.sensor import CellNoise
from imitation_ros.learning.observed import ObservedImitationEM
from imitation_ros.learning.recursions import forward_backward
from support import quick_benchmark


def test_dense_reference_and_hmmlearn_agree_with_ours_on_a_small_map():
    mdp = FlagWorldMDP(parse_map("SF.\n..G\n"))
    sensor = CellNoise(mdp.grid, rho=0.2)
    history = simulate(mdp, 60, seed=2)
    stats = history.counts(mdp.n_states, mdp.n_actions)
    observations = observed(mdp, sensor, history.mentor)
    model = ObservedImitationEM(mdp.n_states, mdp.n_actions, sensor, n_iter=2, tol=0.0,
                                random_state=0).fit(stats, observations)
    chain, emission = chain_matrix(model), emission_matrix(sensor)
    assert np.allclose(chain.sum(axis=1), 1.0) and np.allclose(emission.sum(axis=1), 1.0)
    codes = np.array(observations.frames())
    dense_ll, crossings = dense_forward_backward(chain, emission, codes)
    lattice = model.lattice_
    weight = chain[lattice.pairs[:, 0], lattice.pairs[:, 1]]
    _, _, scale, posterior = forward_backward(
        lattice.node_like, lattice.frame_start, lattice.segment_first, lattice.edge_start,
        lattice.edge_source, lattice.edge_target, lattice.edge_pair, weight)
    ours = np.zeros_like(crossings)
    ours[lattice.pairs[:, 0], lattice.pairs[:, 1]] = posterior
    assert np.max(np.abs(ours - crossings)) <= AGREE
    assert abs(np.log(scale).sum() - dense_ll) <= AGREE
    assert abs(crossings.sum() - (len(codes) - 1)) <= AGREE
    hmm_ll = hmmlearn_model(chain, emission, 1).score(codes[:, None])
    assert abs(hmm_ll - (dense_ll - np.log(mdp.n_states))) <= AGREE


def test_quick_benchmark_runs_and_agrees(tmp_path):
    result = quick_benchmark("forward_backward", tmp_path, timeout=400)
    comparison = result["comparison"]
    assert comparison["max_abs_crossings_diff"] <= AGREE
    assert comparison["abs_log_likelihood_diff"] <= AGREE
    assert comparison["hmmlearn_log_likelihood_diff"] <= AGREE
    assert [row["T"] for row in result["growth"]] == [500, 2000]
