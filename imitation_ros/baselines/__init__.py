"""Baselines for the paper's Fig. 2b: exploration-based learners and learning-from-observation
anchors, all under one interface (:class:`Agent`: reset / act / observe / observe_mentor).

:data:`BASELINES` maps each method id to its class and its default settings (the papers' values
where they state them); :data:`SEARCH_SPACES` declares, next to them, the values
``imitation-ros experiment tune`` may try for each (docs/tuning.md); :func:`make_agent` builds
one for a given MDP. Our own method (ParamImit) is not here: it is the
core's :class:`~imitation_ros.experiments.protocol.ImitationRun`.
"""

from __future__ import annotations

import dataclasses
import inspect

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

#: method id -> setting -> the values the tuning protocol may try (a grid; each method's default
#: is one of its points). Names are those of the agent's ``hyperparameters``: ``epsilon_*`` set
#: the fields of its epsilon schedule. An empty space: no setting changes what the method does
#: (uniform acts at random whatever it learns; the mentor does not learn).
SEARCH_SPACES: dict[str, dict[str, tuple]] = {
    "uniform": {},
    "epsilon_greedy": {"alpha": (0.05, 0.1, 0.2, 0.3, 0.5),
                       "epsilon_end": (0.01, 0.02, 0.05, 0.1),
                       "epsilon_half_life": (500.0, 1000.0, 2000.0, 4000.0, 8000.0)},
    "boltzmann": {"alpha": (0.05, 0.1, 0.2, 0.3, 0.5),
                  "temperature": (0.01, 0.02, 0.03, 0.05, 0.1, 0.3)},
    "ieql_plus": {"alpha": (0.1, 0.2, 0.3, 0.5), "confidence": (0.8, 0.9, 0.95, 0.99),
                  "u_init": (3.0, 10.0, 30.0, 100.0)},
    **{method: {"prior_lambda": (0.01, 0.1, 1.0, 10.0), "prior_alpha": (1.1, 1.5, 2.0, 4.0),
                "prior_beta": (0.01, 0.1, 1.0, 10.0)}
       for method in ("bayes_qs_mom", "bayes_qs_mix", "bayes_vpi_mom", "bayes_vpi_mix")},
    "prioritized_sweeping": {"n_backups": (5, 10, 20), "n_bored": (1, 2, 3, 5, 8)},
    "model_based_bayes": {"n_models": (3, 5, 8), "resample_every": (250, 500, 1000),
                          "reward_prior_sd": (0.003, 0.01, 0.03, 0.1),
                          "prior_count": (1e-4, 1e-3, 1e-2)},
    "rmax": {"m_known": (1, 2, 3, 5, 8, 10, 15, 20)},
    "psrl": {"episode_length": (100, 200, 400, 800),
             "reward_prior_sd": (0.01, 0.03, 0.1, 0.3, 1.0), "prior_count": (1e-4, 1e-3, 1e-2)},
    "bco": {"refit_every": (50, 100, 200, 400), "epsilon_end": (0.01, 0.02, 0.05, 0.1),
            "epsilon_half_life": (250.0, 500.0, 1000.0, 2000.0)},
    "implicit_imitation": {"plan_every": (50, 100), "min_mentor_visits": (1, 2, 3, 5),
                           "feasibility_tv": (0.25, 0.5, 0.75),
                           "epsilon_half_life": (250.0, 500.0, 1000.0, 2000.0)},
    "mentor": {},
}

NEEDS_R_MAX = (PrioritizedSweeping, RMax)


def make_agent(method_id: str, mdp: FlagWorldMDP, rng: np.random.Generator,
               mentor_actions: np.ndarray | None = None, **overrides) -> Agent:
    """The agent of ``method_id`` for ``mdp`` with its default settings; ``overrides`` win
    (keyword settings, or ``epsilon_start``/``epsilon_end``/``epsilon_half_life`` for fields of
    its epsilon schedule, as ``hyperparameters`` names them)."""
    if method_id not in BASELINES:
        raise ValueError(f"unknown baseline {method_id!r}; expected one of {sorted(BASELINES)}")
    cls, settings = BASELINES[method_id]
    settings = {**settings, **_schedule_fields(cls, settings, overrides)}
    if issubclass(cls, NEEDS_R_MAX):
        settings.setdefault("r_max", float(mdp.rewards.max()))
    if cls is MentorAgent:
        if mentor_actions is None:
            raise ValueError("the mentor agent needs the mentor's actions")
        settings["actions"] = mentor_actions
    return cls(mdp.n_states, mdp.n_actions, mdp.gamma, rng, **settings)


def _schedule_fields(cls, settings: dict, overrides: dict) -> dict:
    """``overrides`` with its ``epsilon_*`` entries folded into the agent's ``epsilon``."""
    fields = {k.removeprefix("epsilon_"): v for k, v in overrides.items()
              if k.startswith("epsilon_")}
    rest = {k: v for k, v in overrides.items() if not k.startswith("epsilon_")}
    if not fields:
        return rest
    schedule = settings.get("epsilon", inspect.signature(cls).parameters["epsilon"].default)
    return {**rest, "epsilon": dataclasses.replace(schedule, **fields)}


__all__ = ["Agent", "BASELINES", "SEARCH_SPACES", "make_agent", "BayesianQLearning", "BCO",
           "BoltzmannQLearning", "EpsilonGreedyQLearning", "IEQLPlus", "ImplicitImitation",
           "MentorAgent", "ModelBasedBayes", "PSRL", "PrioritizedSweeping", "RMax",
           "UniformQLearning"]
