"""Baselines for the paper's Fig. 2b: exploration-based learners and learning-from-observation
anchors, all under one interface (:class:`Agent`: reset / act / observe / observe_mentor).

:data:`BASELINES` maps each method id to its class and the settings the experiments use (the
papers' values where they state them, tuned on FlagWorld where they do not; see docs/results.md);
:func:`make_agent` builds one for a given MDP. Our own method (ParamImit) is not here: it is the
core's :class:`~imitation_ros.experiments.protocol.ImitationRun`.
"""

from __future__ import annotations

import numpy as np

from imitation_ros.baselines.agent import Agent
from imitation_ros.baselines.bayesian_q import BayesianQLearning
from imitation_ros.baselines.model_based import PSRL, ModelBasedBayes, PrioritizedSweeping, RMax
from imitation_ros.baselines.observation import BCO, ImplicitImitation, MentorAgent
from imitation_ros.baselines.qlearning import (
    BoltzmannQLearning,
    EpsilonGreedyQLearning,
    IEQLPlus,
    UniformQLearning,
)
from imitation_ros.control.exploration import EpsilonSchedule
from imitation_ros.domain.mdp import FlagWorldMDP

#: method id -> (class, keyword settings). ``r_max`` (the task's largest reward) and the
#: mentor's ``actions`` are filled in by :func:`make_agent`.
BASELINES: dict[str, tuple[type[Agent], dict]] = {
    "uniform": (UniformQLearning, {"alpha": 0.1}),
    "epsilon_greedy": (EpsilonGreedyQLearning,
                       {"alpha": 0.1, "epsilon": EpsilonSchedule(1.0, 0.05, 2000.0)}),
    "boltzmann": (BoltzmannQLearning, {"alpha": 0.3, "temperature": 0.03}),
    "ieql_plus": (IEQLPlus, {"alpha": 0.3, "confidence": 0.95, "u_init": 10.0}),
    "bayes_qs_mom": (BayesianQLearning, {"selection": "sampling", "update": "moment"}),
    "bayes_qs_mix": (BayesianQLearning, {"selection": "sampling", "update": "mixture"}),
    "bayes_vpi_mom": (BayesianQLearning, {"selection": "vpi", "update": "moment"}),
    "bayes_vpi_mix": (BayesianQLearning, {"selection": "vpi", "update": "mixture"}),
    "prioritized_sweeping": (PrioritizedSweeping, {"n_backups": 10, "n_bored": 3}),
    "model_based_bayes": (ModelBasedBayes, {"n_models": 5, "resample_every": 250,
                                           "reward_prior_sd": 0.01}),
    "rmax": (RMax, {"m_known": 5}),
    "psrl": (PSRL, {"episode_length": 200, "reward_prior_sd": 0.1}),
    "bco": (BCO, {"refit_every": 200}),
    "implicit_imitation": (ImplicitImitation, {"plan_every": 50}),
    "mentor": (MentorAgent, {}),
}

NEEDS_R_MAX = (PrioritizedSweeping, RMax)


def make_agent(method_id: str, mdp: FlagWorldMDP, rng: np.random.Generator,
               mentor_actions: np.ndarray | None = None, **overrides) -> Agent:
    """The agent of ``method_id`` for ``mdp`` with its default settings (``overrides`` win)."""
    if method_id not in BASELINES:
        raise ValueError(f"unknown baseline {method_id!r}; expected one of {sorted(BASELINES)}")
    cls, settings = BASELINES[method_id]
    settings = {**settings, **overrides}
    if issubclass(cls, NEEDS_R_MAX):
        settings.setdefault("r_max", float(mdp.rewards.max()))
    if cls is MentorAgent:
        if mentor_actions is None:
            raise ValueError("the mentor agent needs the mentor's actions")
        settings["actions"] = mentor_actions
    return cls(mdp.n_states, mdp.n_actions, mdp.gamma, rng, **settings)


__all__ = ["Agent", "BASELINES", "make_agent", "BayesianQLearning", "BCO", "BoltzmannQLearning",
           "EpsilonGreedyQLearning", "IEQLPlus", "ImplicitImitation", "MentorAgent",
           "ModelBasedBayes", "PSRL", "PrioritizedSweeping", "RMax", "UniformQLearning"]
