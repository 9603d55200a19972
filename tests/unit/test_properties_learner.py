"""Property-based tests of the learner's stream handling against a simple reference.

Random streams mix ordinary steps, gaps, repeats, backwards and negative steps, jumps beyond the
horizon, episode starts (restarts counting from a small step again), out-of-range states and
actions. The learner must count exactly the transitions between consecutive steps of one chain,
count every rejection by its kind, and take a held-back message once its next one confirms it.
"""

import collections

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from imitation_ros.domain.gridmap import flagworld
from imitation_ros.domain.mdp import FlagWorldMDP
from imitation_ros.learning.learner import Admission, ImitationLearner

PROPERTY = settings(max_examples=150, deadline=None)
FACTORED_MDP = FlagWorldMDP(flagworld())
FACTORING = FACTORED_MDP.factoring()
#: A small horizon, so that the random walks cross it.
HORIZON = 4
#: A step change that is a forged message beyond the horizon: the publisher's own count goes on.
FORGED = HORIZON + 2


class ReferenceStream:
    """What the contract says a receiver does with one stream, written as plainly as possible."""

    def __init__(self, who, n_states, possible):
        self.who, self.n_states, self.possible = who, n_states, possible
        self.last = None            # (step, state) of the last accepted message
        self.jumped_from = None     # the step before the chain's last jump ahead
        self.held = None            # (step, state, restart) of a message that may be confirmed
        self.transitions = collections.Counter()
        self.rejected = collections.Counter()
        self.gaps = self.lost_steps = self.episodes = 0

    def reject(self, reason):
        self.rejected[f"{self.who}_{reason}"] += 1
        return Admission(reason)

    def transition(self, previous, state, action):
        self.transitions[(previous, state) if action is None else (previous, action, state)] += 1

    def feed(self, step, start, state, action=None):
        """The admission the learner must return for this message."""
        if not 0 <= state < self.n_states:
            return self.reject("state_out_of_range")
        if step < 0:
            return self.reject("negative_step")
        if step - (self.last[0] if self.last else 0) > HORIZON:
            return self.reject("step_jump")
        held, self.held = self.held, None
        if self.last is None or (start and step > self.last[0]):
            self.episodes += 1
            self.jumped_from = self.last[0] if self.last and step > self.last[0] + 1 else None
            self.last = (step, state)
            return Admission()
        last_step, last_state = self.last
        if not start and step == last_step + 1:
            if not self.possible(last_state, state):
                return self.reject("impossible_transition")
            self.transition(last_state, state, action)
            self.last = (step, state)
            return Admission(previous=last_state)
        if not start and step > last_step:
            self.gaps += 1
            self.lost_steps += step - last_step - 1
            self.jumped_from = last_step
            self.last = (step, state)
            return Admission()
        if held and not start and step == held[0] + 1 and self.possible(held[1], state):
            self.rejected[f"{self.who}_{'unconfirmed_restart' if held[2] else 'backwards_step'}"] \
                -= 1
            if held[2]:
                self.episodes += 1
                self.jumped_from = None
            self.transition(held[1], state, action)
            self.last = (step, state)
            return Admission(previous=held[1], resumed=True)
        if start:
            self.held = (step, state, True)
            return self.reject("unconfirmed_restart")
        if step == last_step:
            return self.reject("repeated_step")
        if self.jumped_from is not None and self.jumped_from < step:
            self.held = (step, state, False)
        return self.reject("backwards_step")


def mostly_in(low, high):
    """Integers in [low, high), and now and then just outside."""
    return st.sampled_from(list(range(low, high)) * 6 + [low - 1, high])


def events(n_states, n_actions):
    """(stream, step change, episode start, state, action) tuples; steps wander both ways."""
    return st.lists(st.tuples(st.sampled_from(["mentor", "observer"]),
                              st.sampled_from([1] * 8 + [0, -1, -3, 2, 5, FORGED]),
                              st.integers(0, 9).map(lambda x: x == 0),
                              mostly_in(0, n_states), mostly_in(0, n_actions)),
                    max_size=120)


def run(learner, possible, stream_events):
    mentor = ReferenceStream("mentor", learner.n_states, possible)
    observer = ReferenceStream("observer", learner.n_states, possible)
    rejected_actions = 0
    cursor = {"mentor": -1, "observer": -1}
    for who, change, start, state, action in stream_events:
        # a (re)started publisher may count from anywhere
        step = abs(change) if start else cursor[who] + change
        if change != FORGED:
            cursor[who] = step
        if who == "mentor":
            assert learner.observe_mentor(step, state, start) == mentor.feed(step, start, state)
        elif not start and not 0 <= action < learner.n_actions:
            assert learner.observe_observer(step, state, action, start) == \
                Admission("action_out_of_range")
            rejected_actions += 1
        else:
            expected = observer.feed(step, start, state, None if start else action)
            assert learner.observe_observer(step, state, action, start) == expected
    return mentor, observer, rejected_actions


def check(learner, mentor, observer, rejected_actions):
    ms, mns, mc = learner.stats.mentor_arrays()
    assert dict(zip(zip(ms.tolist(), mns.tolist()), mc.tolist())) == dict(mentor.transitions)
    os_, oa, ons, oc = learner.stats.observer_arrays()
    assert dict(zip(zip(os_.tolist(), oa.tolist(), ons.tolist()), oc.tolist())) == \
        dict(observer.transitions)
    expected = mentor.rejected + observer.rejected
    if rejected_actions:
        expected["observer_action_out_of_range"] = rejected_actions
    assert learner.rejected == expected
    for tracker, reference in ((learner.mentor_stream, mentor),
                               (learner.observer_stream, observer)):
        assert (tracker.gaps, tracker.lost_steps, tracker.episodes) == \
            (reference.gaps, reference.lost_steps, reference.episodes)


@PROPERTY
@given(st.integers(1, 6), st.integers(1, 4), st.data())
def test_unfactored_streams_match_the_reference(n_states, n_actions, data):
    learner = ImitationLearner(n_states, n_actions, rng=np.random.default_rng(0),
                               max_step_jump=HORIZON)
    stream_events = data.draw(events(n_states, n_actions), label="events")
    check(learner, *run(learner, lambda s, s_next: True, stream_events))


def factored_possible(state, next_state):
    return FACTORING.successor(state, FACTORING.location_of_state[next_state]) == next_state


@st.composite
def factored_events(draw):
    """Mostly possible moves (a true successor of the last state), sometimes any state."""
    mdp = FACTORED_MDP
    raw = draw(events(mdp.n_states, mdp.n_actions))
    out, last = [], {"mentor": mdp.start_state, "observer": mdp.start_state}
    for who, change, start, state, action in raw:
        if 0 <= state < mdp.n_states and draw(st.integers(0, 3)) > 0:
            state = int(FACTORING.successor(last[who], state % mdp.n_locations))
        if 0 <= state < mdp.n_states:
            last[who] = state
        out.append((who, change, start, state, action))
    return out


@PROPERTY
@given(factored_events())
def test_factored_streams_match_the_reference(stream_events):
    mdp = FACTORED_MDP
    learner = ImitationLearner(mdp.n_states, mdp.n_actions, factoring=mdp.factoring(),
                               rng=np.random.default_rng(0), max_step_jump=HORIZON)
    check(learner, *run(learner, factored_possible, stream_events))
