"""Learning from observation: agents that see the mentor's states, never its actions (as ours).

* [bco] Behavioural cloning from observation (Torabi, Warnell & Stone 2018), tabular: an inverse
  model p(a | s, s') counted from the agent's own transitions labels each mentor pair with its
  most likely action (a hard assignment, where EM's E-step is soft and also learns tau from the
  mentor), and the policy is cloned from the labels. Like BCO(alpha) it alternates: act with the
  current clone, refit the inverse model and the clone every ``refit_every`` steps.
* [implicit_imitation] Price & Boutilier (2003): model-based RL whose Bellman backup also offers
  the mentor's observed state-to-state chain as a pseudo-action, used where the mentor has been
  seen at least ``min_mentor_visits`` times and some own action passes the feasibility test
  (untested, or its estimated successor distribution is within total variation
  ``feasibility_tv`` of the mentor's). Where the mentor term wins, the agent takes the feasible
  action that matches the mentor best. Rewards are assumed to depend on the state only, as in
  the paper.

Both explore epsilon-greedily with the schedule of our observer (:class:`EpsilonSchedule`), so
they differ from ParamImit only in what they learn. The mentor itself is :class:`MentorAgent`.
"""

from __future__ import annotations

import collections

import numpy as np

from imitation_ros.baselines.agent import Agent
from imitation_ros.baselines.model import DirichletModel, TabularModel
from imitation_ros.control.exploration import EpsilonSchedule


class MentorCounts:
    """Counts of the mentor's state pairs (s, s')."""

    def __init__(self, n_states: int):
        self.n_states = n_states
        self.pairs: collections.Counter[tuple[int, int]] = collections.Counter()
        self.visits = np.zeros(n_states)

    def add(self, state: int, next_state: int) -> None:
        self.pairs[(state, next_state)] += 1
        self.visits[state] += 1


class EpsilonGreedyImitator(Agent):
    """Shared by the two: epsilon-greedy around ``self.policy_actions`` (-1 = no opinion yet)."""

    observes_mentor = True

    def __init__(self, n_states, n_actions, gamma, rng,
                 epsilon: EpsilonSchedule = EpsilonSchedule()):
        super().__init__(n_states, n_actions, gamma, rng)
        self.epsilon = epsilon
        self.own = DirichletModel(n_states, n_actions)
        self.mentor = MentorCounts(n_states)
        self.policy_actions = np.full(n_states, -1)

    @property
    def hyperparameters(self):
        s = self.epsilon
        return {"epsilon_start": s.start, "epsilon_end": s.end, "epsilon_half_life": s.half_life}

    def act(self, state):
        action = self.policy_actions[state]
        if action < 0 or self.rng.random() < self.epsilon(self.steps):
            return self.random_action()
        return int(action)

    def observe(self, state, action, reward, next_state):
        super().observe(state, action, reward, next_state)
        self.own.add(state, action, reward, next_state)

    def observe_mentor(self, state, next_state):
        self.mentor.add(state, next_state)

    def greedy_actions(self):
        return np.where(self.policy_actions < 0, 0, self.policy_actions)


class BCO(EpsilonGreedyImitator):
    """[bco] Tabular BCO(alpha): inverse model from own data, hard labels, cloned policy."""

    method_id = "bco"

    def __init__(self, n_states, n_actions, gamma, rng, refit_every: int = 200,
                 epsilon: EpsilonSchedule = EpsilonSchedule()):
        super().__init__(n_states, n_actions, gamma, rng, epsilon)
        self.refit_every = refit_every

    @property
    def hyperparameters(self):
        return {**super().hyperparameters, "refit_every": self.refit_every}

    def inverse_model(self, state: int, next_state: int) -> np.ndarray | None:
        """p(a | s, s') from own counts, or None where s -> s' was never seen."""
        own = self.own
        counts = np.sum(own.counts[state] * (own.successors[state] == next_state), axis=1)
        total = counts.sum()
        return counts / total if total > 0 else None

    def infer_action(self, state: int, next_state: int) -> int | None:
        """The most likely action behind a mentor pair, or None if own data says nothing."""
        p = self.inverse_model(state, next_state)
        return None if p is None else self.argmax(p)

    def refit(self) -> None:
        votes = np.zeros((self.n_states, self.n_actions))
        for (s, s_next), count in self.mentor.pairs.items():
            action = self.infer_action(s, s_next)
            if action is not None:
                votes[s, action] += count
        labelled = votes.sum(axis=1) > 0
        self.policy_actions = np.where(labelled, [self.argmax(v) for v in votes], -1)

    def observe(self, state, action, reward, next_state):
        super().observe(state, action, reward, next_state)
        if self.steps % self.refit_every == 0:
            self.refit()


class ImplicitImitation(EpsilonGreedyImitator):
    """[implicit_imitation] Augmented Bellman backups with the mentor's observed chain."""

    method_id = "implicit_imitation"

    def __init__(self, n_states, n_actions, gamma, rng, plan_every: int = 50,
                 min_mentor_visits: int = 2, n_test: int = 3, feasibility_tv: float = 0.5,
                 epsilon: EpsilonSchedule = EpsilonSchedule()):
        super().__init__(n_states, n_actions, gamma, rng, epsilon)
        self.plan_every, self.min_mentor_visits = plan_every, min_mentor_visits
        self.n_test, self.feasibility_tv = n_test, feasibility_tv
        self.plan_actions = np.zeros(n_states, dtype=np.int64)
        self.mentor_used = np.zeros(n_states, dtype=bool)

    @property
    def hyperparameters(self):
        return {**super().hyperparameters, "plan_every": self.plan_every,
                "min_mentor_visits": self.min_mentor_visits, "n_test": self.n_test,
                "feasibility_tv": self.feasibility_tv}

    def mentor_chain(self) -> tuple[np.ndarray, np.ndarray]:
        """Padded [S, K] successors and probabilities of the mentor's observed chain."""
        rows = collections.defaultdict(list)
        for (s, s_next), count in self.mentor.pairs.items():
            rows[s].append((s_next, count))
        width = max((len(v) for v in rows.values()), default=1)
        successors = np.zeros((self.n_states, width), dtype=np.int64)
        probs = np.zeros((self.n_states, width))
        for s, items in rows.items():
            nxt, cnt = zip(*items)
            successors[s, :len(nxt)] = nxt
            probs[s, :len(nxt)] = np.array(cnt) / self.mentor.visits[s]
        return successors, probs

    def mismatch(self, state: int, successors: np.ndarray, probs: np.ndarray) -> np.ndarray:
        """[A] total variation between each own action's estimated successors and the mentor's
        at ``state`` (0 for untested actions: they may still turn out to match)."""
        own = self.own
        own_p = own.transition_probs()[state]
        mentor_on_own = np.array([[probs[successors == s_].sum() for s_ in own.successors[state, a]]
                                  for a in range(self.n_actions)])
        listed = np.arange(own_p.shape[1])[None, :] < own.n_successors[state][:, None]
        overlap = np.sum(np.where(listed, np.minimum(own_p, mentor_on_own), 0.0), axis=1)
        tv = 1.0 - overlap
        return np.where(own.visits[state] < self.n_test, 0.0, tv)

    def plan(self) -> None:
        own, A = self.own, self.n_actions
        known = own.visits > 0
        base = own.optimistic_model(self.gamma, known, 0.0)      # untried pairs: worth nothing
        m_succ, m_probs = self.mentor_chain()
        K = max(base.next_states.shape[2], m_succ.shape[1])
        next_states = np.zeros((self.n_states, A + 1, K), dtype=np.int64)
        probs = np.zeros((self.n_states, A + 1, K))
        next_states[:, :A, :base.next_states.shape[2]] = base.next_states
        probs[:, :A, :base.probs.shape[2]] = base.probs
        state_reward = np.divide(own.reward_sum.sum(1), own.visits.sum(1),
                                 out=np.zeros(self.n_states), where=own.visits.sum(1) > 0)
        rewards = np.concatenate([base.rewards, state_reward[:, None]], axis=1)
        usable = self.mentor.visits >= self.min_mentor_visits
        for s in np.flatnonzero(usable):
            usable[s] = self.mismatch(s, m_succ[s], m_probs[s]).min() <= self.feasibility_tv
        next_states[usable, A, :m_succ.shape[1]] = m_succ[usable]
        probs[usable, A, :m_probs.shape[1]] = m_probs[usable]
        # where the mentor term is not usable the pseudo-action repeats action 0 (a no-op in max)
        next_states[~usable, A] = next_states[~usable, 0]
        probs[~usable, A] = probs[~usable, 0]
        rewards[~usable, A] = rewards[~usable, 0]
        model = TabularModel(next_states, probs, rewards, self.gamma)
        _, q = model.solve(self.plan_actions)
        self.plan_actions = np.argmax(q, axis=1)
        own_best = q[:, :A].max(axis=1)
        self.mentor_used = usable & (q[:, A] > own_best + 1e-9)
        actions = np.argmax(q[:, :A], axis=1)
        for s in np.flatnonzero(self.mentor_used):
            actions[s] = self.argmax(-self.mismatch(s, m_succ[s], m_probs[s]))
        # where every own action looks the same (no reward seen downstream yet) the agent has
        # no opinion and acts at random: a fixed tie-break would walk it into a wall for good
        opinion = (np.ptp(q[:, :A], axis=1) > 1e-12) | self.mentor_used
        self.policy_actions = np.where(opinion, actions, -1)

    def observe(self, state, action, reward, next_state):
        super().observe(state, action, reward, next_state)
        if self.steps % self.plan_every == 0:
            self.plan()


class MentorAgent(Agent):
    """[mentor] The mentor's optimal deterministic policy (it does not learn)."""

    method_id = "mentor"

    def __init__(self, n_states, n_actions, gamma, rng, actions: np.ndarray):
        super().__init__(n_states, n_actions, gamma, rng)
        self.actions = np.asarray(actions, dtype=np.int64)

    @property
    def hyperparameters(self):
        return {"policy": "optimal on the true MDP (value iteration)"}

    def act(self, state):
        return int(self.actions[state])

    def greedy_actions(self):
        return self.actions.copy()
