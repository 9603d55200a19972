"""Learner checkpoints: a restored learner continues exactly where the original was; a damaged or
crafted file is an error that changes nothing, found before it costs memory."""

import io
import json
import struct
import subprocess
import zipfile

import numpy as np
import pytest

from imitation_ros.domain.environment import GridEnvironment
from imitation_ros.domain.gridmap import flagworld, parse_map
from imitation_ros.domain.mdp import FlagWorldMDP
from imitation_ros.errors import UserError
from imitation_ros.learning.checkpoint import restore_checkpoint, save_checkpoint
from imitation_ros.learning.learner import Admission, ImitationLearner
from imitation_ros.ros.monitor import RunMonitor, spin_until
from imitation_ros.seeding import component_rng
from support.reliability_support import reference_learner
from support.ros_support import node_command

EM_OPTIONS = {"n_iter": 60, "tol": 1e-6, "tau_prior": 1e-3, "pi_prior": 1e-2, "init": "random"}


@pytest.fixture(scope="module")
def mdp():
    return FlagWorldMDP(flagworld())


def make_learner(mdp, model, seed=0, **overrides):
    factoring = mdp.factoring() if model == "factored" else None
    options = {**EM_OPTIONS, **overrides}
    return ImitationLearner(mdp.n_states, mdp.n_actions, factoring=factoring,
                            rng=component_rng(seed, "learner"), **options)


def walk(mdp, seed, steps, first_step=0):
    """Mentor and observer messages of two random walks, as the nodes would publish them."""
    rng = np.random.default_rng(seed)
    mentor, observer = GridEnvironment(mdp, rng), GridEnvironment(mdp, rng)
    messages = [("mentor", first_step, mentor.state, True),
                ("observer", first_step, observer.state, -1, True)]
    for t in range(first_step + 1, first_step + steps + 1):
        messages.append(("mentor", t, mentor.step(int(rng.integers(4)))[0], False))
        action = int(rng.integers(4))
        messages.append(("observer", t, observer.step(action)[0], action, False))
    return messages


def feed(learner, messages):
    for who, *fields in messages:
        if who == "mentor":
            learner.observe_mentor(*fields)
        else:
            learner.observe_observer(*fields)


def assert_same_state(a: ImitationLearner, b: ImitationLearner):
    assert a.stats == b.stats
    for sa, sb in ((a.mentor_stream, b.mentor_stream), (a.observer_stream, b.observer_stream)):
        assert vars(sa) == vars(sb)
    assert a.rejected == b.rejected and a.fits == b.fits
    assert a.rng.bit_generator.state == b.rng.bit_generator.state
    np.testing.assert_array_equal(a.model.pi_, b.model.pi_)
    np.testing.assert_array_equal(a.model.tau_.dense(), b.model.tau_.dense())
    assert a.model.log_likelihood_ == b.model.log_likelihood_
    assert a.model.monitor_.history == b.model.monitor_.history


@pytest.mark.parametrize("model", ["unfactored", "factored"])
def test_restored_learner_continues_exactly(mdp, model, tmp_path):
    original = make_learner(mdp, model)
    messages = walk(mdp, seed=1, steps=600)
    feed(original, messages[:700])
    original.fit()
    feed(original, messages[700:900])
    original.observe_mentor(-3, 0)            # a rejection, so the counters are not all zero
    path = tmp_path / "learner.npz"
    save_checkpoint(original, path)

    restored = make_learner(mdp, model, seed=99)   # another random stream: the file must set it
    restore_checkpoint(restored, path)
    assert_same_state(original, restored)      # can republish the same estimate at once

    for learner in (original, restored):
        feed(learner, messages[900:])
        learner.fit()
    assert_same_state(original, restored)
    assert original.fits == 2 and original.stats.n_mentor == 600


def saved_learner(mdp, path, seed, steps):
    """An unfactored learner fed two random walks, and its checkpoint at ``path``."""
    learner = make_learner(mdp, "unfactored")
    feed(learner, walk(mdp, seed=seed, steps=steps))
    save_checkpoint(learner, path)
    return learner


def test_restored_stream_joins_and_gaps_like_the_original(mdp, tmp_path):
    path = tmp_path / "learner.npz"
    original = saved_learner(mdp, path, seed=2, steps=10)
    restored = make_learner(mdp, "unfactored")
    restore_checkpoint(restored, path)
    last = original.mentor_stream.last_payload
    for learner in (original, restored):
        assert learner.observe_mentor(11, last) == Admission(previous=last)   # joins step 10
        assert learner.observe_mentor(11, last) == Admission("repeated_step")
        assert learner.observe_mentor(15, last) == Admission()   # steps 12-14 lost: a gap
    assert_same_state(original, restored)
    assert restored.stats.n_mentor == 11
    assert (restored.mentor_stream.gaps, restored.mentor_stream.lost_steps) == (1, 3)


def test_save_replaces_atomically_and_leaves_no_temporary_file(mdp, tmp_path):
    learner = make_learner(mdp, "unfactored")
    path = tmp_path / "learner.npz"
    save_checkpoint(learner, path)
    feed(learner, walk(mdp, seed=3, steps=20))
    save_checkpoint(learner, path)
    assert [p.name for p in tmp_path.iterdir()] == ["learner.npz"]
    restored = make_learner(mdp, "unfactored")
    restore_checkpoint(restored, path)
    assert restored.stats == learner.stats


def test_save_into_a_missing_directory_is_a_user_error(mdp, tmp_path):
    with pytest.raises(UserError, match="missing"):
        save_checkpoint(make_learner(mdp, "unfactored"), tmp_path / "missing" / "learner.npz")


@pytest.mark.parametrize("other, problem", [
    ({"model": "factored"}, "settings"),
    ({"tau_prior": 0.5}, "tau_prior"),
    ({"map": "#####\n#S.G#\n#####\n"}, "n_states"),
])
def test_checkpoint_for_other_settings_is_refused(mdp, tmp_path, other, problem):
    path = tmp_path / "learner.npz"
    save_checkpoint(make_learner(mdp, "unfactored"), path)
    other = dict(other)
    target_mdp = FlagWorldMDP(parse_map(other.pop("map"))) if "map" in other else mdp
    target = make_learner(target_mdp, other.pop("model", "unfactored"), **other)
    before = target.rng.bit_generator.state
    with pytest.raises(UserError, match=problem) as info:
        restore_checkpoint(target, path)
    assert str(path) in str(info.value)
    assert target.rng.bit_generator.state == before and target.stats.n_distinct == 0


def test_checkpoint_for_another_factoring_is_refused(tmp_path):
    # same sizes, different deterministic CPT: the flags sit elsewhere
    first = FlagWorldMDP(parse_map("#####\n#SFG#\n#...#\n#####\n"))
    second = FlagWorldMDP(parse_map("#####\n#S.G#\n#F..#\n#####\n"))
    assert first.n_states == second.n_states
    path = tmp_path / "learner.npz"
    save_checkpoint(make_learner(first, "factored"), path)
    with pytest.raises(UserError, match="factoring"):
        restore_checkpoint(make_learner(second, "factored"), path)


def corruptions(good: bytes, tmp_path):
    """(name, bytes) of damaged copies of a good checkpoint."""
    flipped = bytearray(good)
    flipped[len(good) // 2] ^= 0xFF
    yield "empty", b""
    yield "garbage", b"this is not a checkpoint\n" * 10
    yield "flipped byte", bytes(flipped)
    for cut in (10, len(good) // 3, len(good) - 30):
        yield f"truncated at {cut}", good[:cut]
    pickled = tmp_path / "pickled.npz"
    np.savez(pickled, format=np.array([{"evil": 1}], dtype=object))
    yield "object array", pickled.read_bytes()
    plain = tmp_path / "plain.npy"
    np.save(plain, np.arange(3))
    yield "a .npy array", plain.read_bytes()
    other = tmp_path / "other.npz"
    np.savez(other, numbers=np.arange(3))
    yield "another npz", other.read_bytes()
    with zipfile.ZipFile(tmp_path / "good.npz") as zf:
        members = {name: zf.read(name) for name in zf.namelist()}
    members["scalars.npy"] = _npy_bytes(tmp_path, np.array(json.dumps({"fits": 1})))
    edited = tmp_path / "edited.npz"
    with zipfile.ZipFile(edited, "w") as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    yield "missing fields", edited.read_bytes()


def _npy_bytes(tmp_path, array):
    path = tmp_path / "member.npy"
    np.save(path, array)
    return path.read_bytes()


def test_damaged_checkpoints_are_user_errors_and_change_nothing(mdp, tmp_path):
    good_path, snapshot = tmp_path / "good.npz", tmp_path / "snapshot.npz"
    saved_learner(mdp, good_path, seed=4, steps=30)
    target = saved_learner(mdp, snapshot, seed=5, steps=5)
    seen = []
    for name, data in corruptions(good_path.read_bytes(), tmp_path):
        bad = tmp_path / f"bad-{len(seen)}.npz"
        bad.write_bytes(data)
        with pytest.raises(UserError) as info:
            restore_checkpoint(target, bad)
        assert str(bad) in str(info.value), name
        assert bad.read_bytes() == data, name           # the bad file is left as it was
        seen.append(name)
    untouched = make_learner(mdp, "unfactored")
    restore_checkpoint(untouched, snapshot)
    assert_same_state(untouched, target)
    assert len(seen) == 10


def test_missing_checkpoint_is_a_user_error(mdp, tmp_path):
    with pytest.raises(UserError, match="no such checkpoint"):
        restore_checkpoint(make_learner(mdp, "unfactored"), tmp_path / "absent.npz")


# -- crafted checkpoints: read like a message from anyone --------------------------------------
def rewritten(good, out, **entries):
    """A copy of the checkpoint ``good`` at ``out`` with ``entries`` (name: an array, or the raw
    bytes of its .npy) in place of its own."""
    with zipfile.ZipFile(good) as zf:
        members = {name: zf.read(name) for name in zf.namelist()}
    for name, value in entries.items():
        members[f"{name}.npy"] = value if isinstance(value, bytes) else _npy_bytes(out.parent,
                                                                                   value)
    with zipfile.ZipFile(out, "w") as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return out


def claiming(path, name, size):
    """``path`` with the uncompressed size its central directory gives entry ``name`` set to
    ``size`` (the entry itself unchanged)."""
    data = bytearray(path.read_bytes())
    record = data.find(b"PK\x01\x02")
    while data[record + 46:record + 46 + int.from_bytes(data[record + 28:record + 30],
                                                        "little")] != name.encode():
        record = data.find(b"PK\x01\x02", record + 1)
    struct.pack_into("<I", data, record + 24, size)
    path.write_bytes(bytes(data))
    return path


def npy_header_only(shape):
    """An .npy of float64 ``shape`` whose data is missing: the header alone."""
    stream = io.BytesIO()
    np.lib.format.write_array_header_1_0(stream, {"descr": "<f8", "fortran_order": False,
                                                  "shape": shape})
    return stream.getvalue()


def crafted_checkpoints(learner, mdp, directory):
    """(name, path, words its error must hold) of crafted files of a few KiB, for a
    learner like ``learner`` (unfactored, in ``mdp``; its checkpoint, fitted once, underneath)."""
    good = directory / "good.npz"
    feed(learner, walk(mdp, seed=6, steps=40))
    learner.fit()
    save_checkpoint(learner, good)
    with np.load(good) as npz:
        pi, tau_default = npz["pi"], npz["tau_default"]
        stream, scalars = npz["mentor_stream"], json.loads(str(npz["scalars"]))
    negative = pi.copy()
    negative[0] = [1.5, -0.5, 0.0, 0.0]
    nan_tau = tau_default.copy()
    nan_tau[3, 1] = np.nan
    huge_step = stream.copy()
    huge_step[0] = 10 ** 15
    deep = "[" * 1500 + "]" * 1500          # (Python's recursion limit is 1000)
    cases = [
        ("deep settings JSON", {"settings": np.array(deep)}, "nested too deeply"),
        ("deep scalars JSON", {"scalars": np.array(json.dumps({**scalars, "rejected": 0})[:-1] +
                                                   ', "deep": ' + deep + "}")},
         "nested too deeply"),
        ("settings JSON too long", {"settings": np.array(" " * 5000)}, "more than"),
        ("10^12-element header", {"tau_values": npy_header_only((10 ** 12,))},
         "describes 8000000000000 bytes"),
        ("policy larger than the learner's", {"pi": np.full((mdp.n_states + 1, 4), 0.25)},
         "more than a checkpoint of this learner can"),
        ("negative policy", {"pi": negative}, "policy is not a distribution"),
        ("unnormalised policy", {"pi": pi * 2}, "policy is not a distribution"),
        ("NaN dynamics", {"tau_default": nan_tau}, "dynamics are not a distribution"),
        ("huge step", {"mentor_stream": huge_step}, "beyond the horizon"),
    ]
    out = [(name, rewritten(good, directory / f"crafted-{i}.npz", **entries), words)
           for i, (name, entries, words) in enumerate(cases)]
    gib = claiming(rewritten(good, directory / "crafted-gib.npz"), "pi.npy", 3 * 2 ** 30)
    return out + [("3 GiB entry", gib, "claims 3221225472 bytes")]


def test_crafted_checkpoints_are_refused_before_they_cost_memory(mdp, tmp_path):
    target = saved_learner(mdp, tmp_path / "snapshot.npz", seed=7, steps=5)
    before = target.to_state()
    crafted = crafted_checkpoints(make_learner(mdp, "unfactored"), mdp, tmp_path)
    for name, path, words in crafted:
        data = path.read_bytes()
        assert len(data) < 64 * 1024, name                # tiny, whatever it claims
        with pytest.raises(UserError, match=words) as info:
            restore_checkpoint(target, path)
        assert str(path) in str(info.value) and "\n" not in str(info.value), name
        assert path.read_bytes() == data, name
    untouched = make_learner(mdp, "unfactored")
    restore_checkpoint(untouched, tmp_path / "snapshot.npz")
    assert_same_state(untouched, target)
    assert target.to_state().fits == before.fits
    assert len(crafted) == 10


@pytest.mark.ros
def test_em_learner_refuses_crafted_checkpoints_in_one_line(mdp, tmp_path, ros_context):
    """Each crafted file, given to em_learner: one line, exit 2, nothing published, the file as
    it was (the nodes run side by side, a monitor here listening for anything they publish)."""
    context, executor = ros_context
    monitor = RunMonitor(context=context, dynamics=True)
    executor.add_node(monitor)
    crafted = crafted_checkpoints(reference_learner("unfactored", 0), mdp, tmp_path)
    picked = [c for c in crafted if c[0] in ("deep settings JSON", "10^12-element header",
                                              "3 GiB entry", "negative policy", "NaN dynamics",
                                              "huge step")]
    before = {path: path.read_bytes() for _, path, _ in picked}
    procs = [(name, path, words, subprocess.Popen(
        node_command("em_learner", "-r", f"__node:=learner_{i}", "-p", "min_subscribers:=0",
                     "-p", f"checkpoint_path:={path}"),
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True))
        for i, (name, path, words) in enumerate(picked)]
    try:
        for name, path, words, proc in procs:
            _, stderr = proc.communicate(timeout=60)
            lines = stderr.strip().splitlines()
            assert proc.returncode == 2 and len(lines) == 1, (name, stderr)
            assert str(path) in lines[0] and words in lines[0], (name, lines[0])
            assert path.read_bytes() == before[path], name
    finally:
        for *_, proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    spin_until(executor, lambda: False, 1.0)     # anything published would have arrived
    assert (monitor.fits, monitor.policy, monitor.dynamics) == ([], None, None)
    assert not monitor.ignored
