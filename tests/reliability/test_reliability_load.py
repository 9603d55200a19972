"""Load and a killed recorder, over real DDS: the scenarios of benchmarks/bench_reliability.py
at reduced size (the benchmark holds the load for 60 s and reports the figures).

- mentor_sim free at 1000 Hz for 10 s with the recorder and em_learner, reliable QoS: the bag
  holds every step (by step counter), the learner misses none, its memory stays flat and its
  distinct transitions stay bounded.
- mentor_sim free at 1000 Hz for 10,000 steps, taken by em_learner and a raw rclpy subscriber
  (benchmarks/bench_intake.py, which runs it at the top rate): the learner's own count at its
  last fit, which comes only once it has taken the last step, has every transition, no step lost
  and no gap; its memory stays flat. (Steps are lost only if the learner falls more than the
  publisher's depth, 1000 messages, behind: a second at this rate; its fits run in a worker
  thread, so they never hold the intake up.)
- The recorder killed with SIGKILL once it has every message: what `bag repair` recovers is a
  complete prefix, and what it lost of the reliable stream fits in the open chunk (plus
  the file's write buffer).
"""

import io

import pytest

from benchmarks.bench_intake import live
from benchmarks.bench_reliability import killed_recorder, load
from imitation_ros.bags import BagError, BagReader

pytestmark = pytest.mark.ros

RATE, SECONDS = 1000.0, 10.0
#: Growth of the learner's resident memory allowed once warm (a leak of a few hundred bytes per
#: message would pass it within the run).
RSS_GROWTH_KIB = 2048


def test_load_every_step_recorded_and_learner_memory_flat(tmp_path):
    result = load(RATE, SECONDS, tmp_path, refit_every=2000)
    assert result["exit_codes"] == {"mentor_sim": 0, "em_learner": 0, "recorder": 0}
    assert result["published_steps"] >= RATE * SECONDS / 2
    assert result["missing_steps"] == 0 and result["duplicate_steps"] == 0
    assert result["recorded_steps"] == result["published_steps"]
    learner = result["learner"]
    assert learner["gaps"] == 0 and learner["fits"] >= 2
    assert learner["rss_warm_max_kib"] - learner["rss_warm_min_kib"] < RSS_GROWTH_KIB, learner
    # counts, not histories: a few hundred distinct transitions for thousands of steps
    assert 0 < learner["n_distinct"][-1] < learner["n_mentor"] / 10


def test_learner_takes_every_step_at_load(tmp_path):
    steps, refit_every = 10_000, 2000
    result = live(RATE, steps, refit_every, tmp_path)
    learner, raw = result["learner"], result["raw"]
    assert learner["n_mentor"] == steps, learner         # every transition of steps 0..steps
    assert learner["lost_steps"] == 0 and learner["gaps"] == 0, learner
    assert learner["fits"] == steps // refit_every
    assert raw["lost_steps"] == 0, raw
    assert learner["rss_warm_growth_kib"] < RSS_GROWTH_KIB, learner


@pytest.mark.parametrize("chunk_size", [64 * 1024])
def test_sigkilled_recorder_loses_at_most_its_open_chunk(tmp_path, chunk_size):
    result = killed_recorder(4000, chunk_size, tmp_path)
    assert result["recorder_exit"] == -9
    assert result["kept_is_prefix"]
    assert all(kept > 0 for kept in result["kept"].values())
    # mentor/state is reliable: what of it is lost was in the open chunk or the write buffer
    assert result["lost_state_record_bytes"] <= chunk_size + io.DEFAULT_BUFFER_SIZE + \
        result["max_record_bytes"]
    # as killed, the bag has no summary: readers need the repair
    with pytest.raises(BagError):
        BagReader(tmp_path / f"killed_{chunk_size}")
