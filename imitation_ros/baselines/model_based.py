"""Model-based learners: they count their own transitions (:class:`DirichletModel`) and plan.

* [prioritized_sweeping] Moore & Atkeson (1993): a few Bellman backups per step, ordered by how
  much a state's value may have changed, with optimism for pairs tried fewer than ``n_bored``
  times.
* [rmax] Brafman & Tennenholtz (2002): pairs tried fewer than ``m_known`` times are worth
  r_max / (1 - gamma); replan whenever a pair becomes known.
* [psrl] posterior sampling (Osband, Russo & Van Roy 2013): draw one model from the posterior,
  follow its optimal policy for an episode of ``episode_length`` steps, draw again; an episode
  also ends when a pair is tried for the first time (the one case of TSDE's doubling rule,
  Ouyang et al. 2017, that we keep: a sample's guess about an untried pair, e.g. a wall bump
  paying well, is refuted by one try, and keeping it would waste the rest of the episode; the
  full rule resamples hundreds of times per 1,000 steps here).
* [model_based_bayes] Dearden, Friedman & Andre (1999): draw ``n_models`` models from the
  Dirichlet posterior every ``resample_every`` steps and when a pair is tried for the first
  time (global sampling), solve them (as one stacked MDP), and act on the sampled Q-values by
  myopic value of perfect information.

``r_max`` is the largest reward of the task (the usual assumption of optimistic methods).
"""

from __future__ import annotations

import heapq

import numpy as np

from imitation_ros.baselines.agent import Agent
from imitation_ros.baselines.model import DirichletModel, TabularModel


def stack_models(models: list[TabularModel]) -> TabularModel:
    """The models side by side as one MDP (model i's states offset by i * S), so a single
    vectorised value iteration solves them all."""
    n = models[0].n_states
    width = max(m.next_states.shape[2] for m in models)

    def padded(array, i):
        extra = width - array.shape[2]
        return np.pad(array, ((0, 0), (0, 0), (0, extra))) + (i * n if array.dtype.kind == "i"
                                                              else 0)

    return TabularModel(np.concatenate([padded(m.next_states, i) for i, m in enumerate(models)]),
                        np.concatenate([padded(m.probs, 0) for m in models]),
                        np.concatenate([m.rewards for m in models]), models[0].gamma)


class ModelBasedAgent(Agent):
    """Shared parts: the model, the current values and greedy action choice on a Q table."""

    def __init__(self, n_states, n_actions, gamma, rng, prior_count: float = 1e-3):
        super().__init__(n_states, n_actions, gamma, rng)
        self.model = DirichletModel(n_states, n_actions, prior_count)
        self.values = np.zeros(n_states)
        self.q = np.zeros((n_states, n_actions))

    @property
    def hyperparameters(self) -> dict:
        return {"prior_count": self.model.prior_count, "planner": "policy iteration (exact)"}

    def act(self, state):
        return self.argmax(self.q[state])

    def observe(self, state, action, reward, next_state):
        super().observe(state, action, reward, next_state)
        self.model.add(state, action, reward, next_state)

    def greedy_actions(self):
        return np.argmax(self.q, axis=1)


class PrioritizedSweeping(ModelBasedAgent):
    """[prioritized_sweeping] Up to ``n_backups`` full backups per real step, highest priority
    first; a backup of s whose value moves by d gives each predecessor (p, b) the priority
    tau(s | p, b) * d (ignored below ``min_priority``)."""

    method_id = "prioritized_sweeping"

    def __init__(self, n_states, n_actions, gamma, rng, r_max: float = 1.0,
                 n_backups: int = 10, n_bored: int = 3, min_priority: float = 1e-4,
                 prior_count: float = 1e-3):
        super().__init__(n_states, n_actions, gamma, rng, prior_count)
        self.r_max, self.n_backups, self.n_bored = r_max, n_backups, n_bored
        self.min_priority = min_priority
        self.optimistic_value = r_max / (1 - gamma)
        self.values[:] = self.optimistic_value
        self.q[:] = self.optimistic_value
        self._queue: list[tuple[float, int]] = []
        self._priority: dict[int, float] = {}

    @property
    def hyperparameters(self):
        return {"r_max": self.r_max, "n_backups": self.n_backups, "n_bored": self.n_bored,
                "min_priority": self.min_priority}

    def _backup(self, state: int) -> float:
        """Back up one state from the model; return how much its value moved."""
        m = self.model
        q = m.reward_sum[state] / np.maximum(m.visits[state], 1) + self.gamma * np.sum(
            m.counts[state] * self.values[m.successors[state]], axis=1) \
            / np.maximum(m.visits[state], 1)
        q = np.where(m.visits[state] < self.n_bored, self.optimistic_value, q)
        self.q[state] = q
        new = q.max()
        change = abs(new - self.values[state])
        self.values[state] = new
        return change

    def _push(self, state: int, priority: float) -> None:
        if priority > self._priority.get(state, 0.0):
            self._priority[state] = priority
            heapq.heappush(self._queue, (-priority, state))

    def observe(self, state, action, reward, next_state):
        super().observe(state, action, reward, next_state)
        self._push(state, np.inf)
        for _ in range(self.n_backups):
            if not self._queue:
                break
            priority, s = heapq.heappop(self._queue)
            if self._priority.get(s) != -priority:
                continue                                  # a stale entry
            del self._priority[s]
            change = self._backup(s)
            for p, b in self.model.predecessors[s]:
                pri = self.model.probability(p, b, s) * change
                if pri > self.min_priority:
                    self._push(p, pri)


class RMax(ModelBasedAgent):
    """[rmax] Greedy on the optimistic model; replans when a pair reaches ``m_known`` visits."""

    method_id = "rmax"

    def __init__(self, n_states, n_actions, gamma, rng, r_max: float = 1.0, m_known: int = 5):
        super().__init__(n_states, n_actions, gamma, rng)
        self.r_max, self.m_known = r_max, m_known
        self.values[:] = r_max / (1 - gamma)
        self.q[:] = r_max / (1 - gamma)
        self.replans = 0

    @property
    def hyperparameters(self):
        return {"r_max": self.r_max, "m_known": self.m_known,
                "planner": "policy iteration (exact)"}

    def observe(self, state, action, reward, next_state):
        super().observe(state, action, reward, next_state)
        if self.model.visits[state, action] == self.m_known:
            known = self.model.visits >= self.m_known
            planning = self.model.optimistic_model(self.gamma, known, self.r_max)
            self.values, self.q = planning.solve(self.greedy_actions())
            self.replans += 1


class PSRL(ModelBasedAgent):
    """[psrl] Follow the optimal policy of one posterior sample for ``episode_length`` steps."""

    method_id = "psrl"

    def __init__(self, n_states, n_actions, gamma, rng, episode_length: int = 200,
                 prior_count: float = 1e-3, reward_prior_sd: float = 1.0,
                 reward_noise_sd: float = 0.0):
        super().__init__(n_states, n_actions, gamma, rng, prior_count)
        if episode_length < 1:
            raise ValueError("episode_length must be >= 1")
        self.episode_length = episode_length
        self.reward_prior_sd, self.reward_noise_sd = reward_prior_sd, reward_noise_sd
        self.episodes = 0

    @property
    def hyperparameters(self):
        return {**super().hyperparameters, "episode_length": self.episode_length,
                "reward_prior_sd": self.reward_prior_sd, "reward_noise_sd": self.reward_noise_sd}

    def reset(self, state):
        self._resample()

    def _resample(self):
        sample = self.model.sample(self.rng, self.gamma, self.reward_prior_sd,
                                   self.reward_noise_sd)
        self.values, self.q = sample.solve(self.greedy_actions())
        self.episodes += 1

    def observe(self, state, action, reward, next_state):
        super().observe(state, action, reward, next_state)
        if self.steps % self.episode_length == 0 or self.model.visits[state, action] == 1:
            self._resample()


class ModelBasedBayes(ModelBasedAgent):
    """[model_based_bayes] Myopic VPI on Q-values of ``n_models`` sampled models.

    For the action a1 of highest mean sampled Q, VPI = mean_i (Q_mean(a2) - Q_i(a1))^+ with a2
    the second best; for any other action a, VPI = mean_i (Q_i(a) - Q_mean(a1))^+. The agent takes
    argmax_a Q_mean(a) + VPI(a).
    """

    method_id = "model_based_bayes"

    def __init__(self, n_states, n_actions, gamma, rng, n_models: int = 10,
                 resample_every: int = 250, prior_count: float = 1e-3,
                 reward_prior_sd: float = 1.0, reward_noise_sd: float = 0.0):
        super().__init__(n_states, n_actions, gamma, rng, prior_count)
        if n_models < 2 or resample_every < 1:
            raise ValueError("need n_models >= 2 and resample_every >= 1")
        self.n_models, self.resample_every = n_models, resample_every
        self.reward_prior_sd, self.reward_noise_sd = reward_prior_sd, reward_noise_sd
        self.sample_values = np.zeros((n_models, n_states))
        self.sample_q = np.zeros((n_models, n_states, n_actions))

    @property
    def hyperparameters(self):
        return {**super().hyperparameters, "n_models": self.n_models,
                "resample_every": self.resample_every, "reward_prior_sd": self.reward_prior_sd,
                "reward_noise_sd": self.reward_noise_sd}

    def reset(self, state):
        self._resample()

    def _resample(self):
        samples = [self.model.sample(self.rng, self.gamma, self.reward_prior_sd,
                                     self.reward_noise_sd) for _ in range(self.n_models)]
        previous = np.argmax(self.sample_q, axis=2).ravel()
        values, q = stack_models(samples).solve(previous)
        self.sample_values = values.reshape(self.n_models, self.n_states)
        self.sample_q = q.reshape(self.n_models, self.n_states, self.n_actions)
        self.q = self.sample_q.mean(axis=0)

    def vpi(self, state: int) -> np.ndarray:
        samples, mean = self.sample_q[:, state, :], self.q[state]
        order = np.argsort(-mean, kind="stable")
        best, second = order[0], order[1]
        gain = np.maximum(samples - mean[best], 0.0).mean(axis=0)
        gain[best] = np.maximum(mean[second] - samples[:, best], 0.0).mean()
        return gain

    def act(self, state):
        return self.argmax(self.q[state] + self.vpi(state))

    def observe(self, state, action, reward, next_state):
        super().observe(state, action, reward, next_state)
        if self.steps % self.resample_every == 0 or self.model.visits[state, action] == 1:
            self._resample()
