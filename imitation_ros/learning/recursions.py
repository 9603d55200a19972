"""The compiled recursions of :mod:`imitation_ros.learning.observed`: the lattice's edges and
forward-backward over them, with numba (a step costs O(edges)).

A module of their own, which observed.py imports at the first lattice it builds: numba's import
(about 0.13 s) is then paid by the processes that fit through a sensor, not by every node and
command that imports the learner.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def _allowed(s, s_next, factored, n_masks, picked, clearing):
    """Whether the model allows s -> s_next (factored: the flags' CPT; unfactored: always)."""
    if not factored:
        return True
    location, mask = s // n_masks, s % n_masks
    kept = 0 if location == clearing else mask
    next_location = s_next // n_masks
    return s_next == next_location * n_masks + (kept | picked[next_location])


@numba.njit(cache=True)
def count_edges(node_state, frame_start, segment_first, factored, n_masks, picked, clearing):
    """edge_start: the first edge into each frame."""
    n_frames = len(frame_start) - 1
    edge_start = np.zeros(n_frames + 1, dtype=np.int64)
    for t in range(n_frames):
        edges = 0
        if t > 0 and not segment_first[t]:
            for i in range(frame_start[t - 1], frame_start[t]):
                for j in range(frame_start[t], frame_start[t + 1]):
                    if _allowed(node_state[i], node_state[j], factored, n_masks, picked,
                                clearing):
                        edges += 1
        edge_start[t + 1] = edge_start[t] + edges
    return edge_start


@numba.njit(cache=True)
def list_edges(node_state, frame_start, segment_first, factored, n_masks, picked, clearing,
                edge_start, n_states):
    n_edges = edge_start[-1]
    source = np.empty(n_edges, dtype=np.int32)
    target = np.empty(n_edges, dtype=np.int32)
    key = np.empty(n_edges, dtype=np.int64)
    e = 0
    for t in range(1, len(frame_start) - 1):
        if segment_first[t]:
            continue
        for i in range(frame_start[t - 1], frame_start[t]):
            for j in range(frame_start[t], frame_start[t + 1]):
                if _allowed(node_state[i], node_state[j], factored, n_masks, picked, clearing):
                    source[e], target[e] = i, j
                    key[e] = node_state[i] * n_states + node_state[j]
                    e += 1
    return source, target, key


@numba.njit(cache=True)
def forward_backward(node_like, frame_start, segment_first, edge_start, edge_source, edge_target,
                     edge_pair, pair_weight):
    """Scaled forward-backward on the lattice with the chain's weight ``pair_weight[p]`` of each
    pair: (alpha, beta, scale, pair_posterior). alpha and beta are per node (alpha * beta is the
    node's posterior), ``scale[t]`` the frame's normaliser (sum of log scale = log-likelihood),
    ``pair_posterior[p]`` the expected number of times pair p is crossed."""
    n_frames = len(frame_start) - 1
    alpha = np.zeros(len(node_like))
    beta = np.zeros(len(node_like))
    scale = np.ones(n_frames)
    for t in range(n_frames):
        a, b = frame_start[t], frame_start[t + 1]
        if segment_first[t]:
            for j in range(a, b):
                alpha[j] = 1.0
        for e in range(edge_start[t], edge_start[t + 1]):
            alpha[edge_target[e]] += alpha[edge_source[e]] * pair_weight[edge_pair[e]]
        total = 0.0
        for j in range(a, b):
            alpha[j] *= node_like[j]
            total += alpha[j]
        scale[t] = total
        if total > 0:
            for j in range(a, b):
                alpha[j] /= total
    posterior = np.zeros(len(pair_weight))
    for t in range(n_frames - 1, -1, -1):
        a, b = frame_start[t], frame_start[t + 1]
        if t == n_frames - 1 or segment_first[t + 1]:
            for i in range(a, b):
                beta[i] = 1.0
            continue
        norm = scale[t + 1]
        if norm <= 0:
            continue
        for e in range(edge_start[t + 1], edge_start[t + 2]):
            j = edge_target[e]
            term = pair_weight[edge_pair[e]] * node_like[j] * beta[j] / norm
            beta[edge_source[e]] += term
            posterior[edge_pair[e]] += alpha[edge_source[e]] * term
    return alpha, beta, scale, posterior


@numba.njit(cache=True)
def edge_posteriors(node_like, frame_start, edge_start, edge_source, edge_target, edge_pair,
                     pair_weight, alpha, beta, scale, first_frame, last_frame):
    """The expected crossings of each pair by the edges into frames [first_frame, last_frame)
    alone (from a :func:`forward_backward` run's alpha, beta and scale)."""
    posterior = np.zeros(len(pair_weight))
    for t in range(max(first_frame, 1), last_frame):
        if scale[t] <= 0:
            continue
        for e in range(edge_start[t], edge_start[t + 1]):
            j = edge_target[e]
            posterior[edge_pair[e]] += (alpha[edge_source[e]] * pair_weight[edge_pair[e]] *
                                        node_like[j] * beta[j] / scale[t])
    return posterior
