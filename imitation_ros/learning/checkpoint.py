"""Learner checkpoints: an :class:`ImitationLearner`'s :meth:`~ImitationLearner.to_state` in one
``.npz`` file.

A restarted ``em_learner`` restores its counts, both stream trackers (so the next message joins
or gaps exactly as it would have), its rejection counters, the number of fits, its random stream
(so the next refit draws the same initialisation) and the current estimate (so it can republish
at once); with a sensor, the mentor's observations too, and with a window, the past its last fit
settled (so the next refit goes on from it as it would have). The file holds plain arrays and
JSON text only: it is loaded with ``allow_pickle=False``. This module is the file format; whether
a state suits the learner (a file written for other settings is refused) is
:meth:`ImitationLearner.load_state`'s to check.

Writes are atomic: a temporary file in the same directory, fsync, then ``os.replace``; a crash
leaves either the old checkpoint or the new one, never half of one.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from imitation_ros import settings
from imitation_ros.domain.mdp import LocationFactoring
from imitation_ros.domain.sensor import Likelihood, Pose
from imitation_ros.errors import UserError
from imitation_ros.learning.em import DynamicsEstimate, EMState
from imitation_ros.learning.learner import (
    Held,
    ImitationLearner,
    LearnerState,
    StreamState,
    same_estimate,
)
from imitation_ros.learning.observed import MentorObservations, SettledPast

FORMAT = "imitation_ros.learner_checkpoint"
#: 2: the streams' state has the jump and the held message too. 3: a windowed learner's settled
#: past (``settled_*`` entries and scalars; the learner's settings say its window).
VERSION = 3
#: The versions read: a version 2 file is a version 3 one without a settled past.
READABLE_VERSIONS = (2, 3)
_STREAM_FIELDS = ("last_step", "last_payload", "gaps", "lost_steps", "episodes", "jumped_from",
                  "held_step", "held_payload", "held_restart")
#: Stands for a stream's None values (never negative in an accepted message).
_MISSING = -1
#: The entries read before the others (what the file is, whom it was written for), and their
#: most bytes (numpy's str arrays take 4 bytes a character).
FIRST_ENTRIES = {"format": 4 * len(FORMAT), "version": 8, "settings": 4 * 4096}
#: The scalars' JSON: at most this many characters besides the EM objective history (which has
#: at most em n_iter + 1 numbers of at most HISTORY_CHARS characters each).
SCALARS_CHARS = 64 * 1024
HISTORY_CHARS = 32
#: A learner with a sensor keeps every mentor frame: the most a checkpoint holds (the file's size
#: bounds each entry too), and each frame's row: (code or x, y, covariance xx, xy, yx, yy), NaN
#: where a value is absent (a code has no y; a pose without its own covariance; a missing frame
#: is all NaN).
MAX_FRAMES = 2 ** 28
FRAME_ROW = 6


def save_checkpoint(learner: ImitationLearner | LearnerState, path: str | Path) -> None:
    """Write ``learner``'s complete state (or that state itself) to ``path`` atomically."""
    path = Path(path)
    arrays = _encode(learner if isinstance(learner, LearnerState) else learner.to_state())
    try:
        handle = tempfile.NamedTemporaryFile(dir=path.parent, prefix=f".{path.name}.",
                                             suffix=".tmp", delete=False)
    except OSError as exc:
        raise UserError(f"{path}: cannot write the checkpoint: {exc.strerror or exc}") from None
    try:
        with handle:
            np.savez(handle, **arrays)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(handle.name, path)
    except BaseException:
        Path(handle.name).unlink(missing_ok=True)
        raise
    _fsync_directory(path.parent)


def restore_checkpoint(learner: ImitationLearner, path: str | Path) -> None:
    """Load ``path`` into ``learner``, which must have been built with the same settings.

    The learner is changed only if the whole checkpoint is valid; otherwise a :class:`UserError`
    names the file and the problem.
    """
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: no such checkpoint")
    try:
        with _Entries(path) as entries:
            arrays = {name: entries.load(name, limit) for name, limit in FIRST_ENTRIES.items()
                      if name in entries}
            # another learner's checkpoint is refused by its settings, not by its sizes
            _check_format(arrays)
            learner.check_settings(json.loads(str(arrays["settings"])))
            limits = _entry_bytes(learner)
            arrays.update((name, entries.load(name, limits.get(name)))
                          for name in entries.names if name not in arrays)
        state = _decode(arrays)
    except KeyError as exc:
        raise UserError(f"{path}: invalid checkpoint: the entry {exc} is missing") from None
    except RecursionError:
        raise UserError(f"{path}: invalid checkpoint: its JSON is nested too deeply") from None
    except _Unreadable as exc:
        raise UserError(f"{path}: not a readable checkpoint (corrupted or truncated: "
                        f"{_one_line(exc)})") from None
    except (ValueError, TypeError) as exc:
        raise UserError(f"{path}: invalid checkpoint: {_one_line(exc)}") from None
    try:
        learner.load_state(state)
    except (ValueError, TypeError) as exc:
        raise UserError(f"{path}: invalid checkpoint: {_one_line(exc)}") from None


def _one_line(exc: Exception) -> str:
    return " ".join(str(exc).split())


# -- reading: each entry bounded before it is loaded -------------------------------------------
class _Unreadable(ValueError):
    """The file is no npz archive, or one of its entries cannot be (or must not be) read."""


def _entry_bytes(learner: ImitationLearner) -> dict[str, int]:
    """The most data, in bytes, each array entry of a checkpoint of ``learner`` can hold."""
    S, A = learner.n_states, learner.n_actions
    C = S if learner.factoring is None else learner.factoring.n_locations
    history = learner.em_options.get("n_iter", settings.default("em_n_iter")) + 1
    elements = {"mentor_stream": len(_STREAM_FIELDS), "observer_stream": len(_STREAM_FIELDS),
                "pi": S * A, "tau_shape": 3, "tau_keys": C * A * C, "tau_values": C * A * C,
                "tau_default": C * A, "counts_shape": 2, "counts_mentor_keys": S * S,
                "counts_mentor_counts": S * S, "counts_observer_keys": S * A * S,
                "counts_observer_counts": S * A * S, "factoring_n_masks": 1,
                "factoring_picked": C, "factoring_clearing_location": 1,
                "observation_lengths": MAX_FRAMES, "observation_frames": FRAME_ROW * MAX_FRAMES,
                "observation_last_step": 1, "settled_pair_keys": S * S,
                "settled_pair_counts": S * S, "settled_boundary_states": S,
                "settled_boundary_weights": S}
    # numbers take 8 bytes at most, characters 4 (numpy's str arrays are UCS-4)
    return {"scalars": 4 * (SCALARS_CHARS + HISTORY_CHARS * history),
            **{name: 8 * n for name, n in elements.items()}}


class _Entries:
    """The npz archive ``path``, opened; :meth:`load` reads one entry once its header has been
    checked against the bytes it holds, the file's size and a limit."""

    def __init__(self, path: Path):
        try:
            self.archive = zipfile.ZipFile(path)
        except (OSError, zipfile.BadZipFile) as exc:
            raise _Unreadable(f"not an npz archive: {exc}") from None
        self.size = path.stat().st_size
        self.entries = {entry.filename.removesuffix(".npy"): entry
                        for entry in self.archive.infolist()}
        self.names = list(self.entries)

    def __enter__(self) -> "_Entries":
        return self

    def __exit__(self, *exc_info) -> None:
        self.archive.close()

    def __contains__(self, name: str) -> bool:
        return name in self.entries

    def load(self, name: str, limit: int | None) -> np.ndarray:
        """The array ``name``, of at most ``limit`` bytes (None: no checkpoint has it)."""
        entry = self.entries[name]
        try:
            if limit is None or not entry.filename.endswith(".npy"):
                raise _Unreadable(f"an entry {entry.filename!r} no checkpoint has")
            if entry.file_size > self.size:
                raise _Unreadable(f"the entry {name!r} claims {entry.file_size} bytes, more "
                                  f"than the file's {self.size}")
            with self.archive.open(entry) as member:
                version = np.lib.format.read_magic(member)
                read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else \
                    np.lib.format.read_array_header_2_0
                shape, _, dtype = read_header(member)
                data = math.prod(shape) * dtype.itemsize
                if dtype.hasobject:
                    raise _Unreadable(f"the entry {name!r} holds Python objects")
                if member.tell() + data != entry.file_size:
                    raise _Unreadable(f"the entry {name!r} describes {data} bytes of data but "
                                      f"holds {entry.file_size - member.tell()}")
                if data > limit:
                    raise _Unreadable(f"the entry {name!r} holds {data} bytes, more than a "
                                      f"checkpoint of this learner can ({limit})")
            with self.archive.open(entry) as member:
                return np.lib.format.read_array(member, allow_pickle=False)
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            if isinstance(exc, _Unreadable):
                raise
            raise _Unreadable(f"the entry {name!r}: {exc}") from None


# -- encoding ---------------------------------------------------------------------------------
def _encode(state: LearnerState) -> dict[str, np.ndarray]:
    model, tau = state.model, state.model.tau
    scalars = {
        "rejected": state.rejected, "fits": state.fits, "rng": state.rng,
        # monitor_iter (always n_iter) for programs that read it; this one derives it from history
        "model": {"log_likelihood": model.log_likelihood, "objective": model.objective,
                  "n_iter": model.n_iter, "converged": model.converged,
                  "fit_seconds": model.fit_seconds, "history": list(model.history),
                  "monitor_iter": model.n_iter, "monitor_scale": model.scale},
    }
    if state.settled is not None:
        # its estimate is the model's (the fit that left it): not written twice
        if not same_estimate(state.settled.pi, state.settled.tau, model.pi, tau):
            raise ValueError("the settled past was left by another estimate than the model's")
        scalars["settled"] = {"n_frames": state.settled.n_frames,
                              "log_likelihood": state.settled.log_likelihood}
    arrays = {
        "format": np.array(FORMAT), "version": np.array(VERSION),
        "settings": np.array(json.dumps(state.settings, sort_keys=True)),
        "scalars": np.array(json.dumps(scalars)),
        "mentor_stream": _stream_array(state.mentor_stream),
        "observer_stream": _stream_array(state.observer_stream),
        "pi": model.pi, "tau_shape": np.array([tau.n_contexts, tau.n_actions, tau.n_outcomes]),
        "tau_keys": tau.keys, "tau_values": tau.values, "tau_default": tau.default,
    }
    arrays.update({f"counts_{k}": v for k, v in state.counts.items()})
    if state.factoring is not None:
        arrays.update({f"factoring_{k}": v for k, v in state.factoring.to_arrays().items()})
    if state.observations is not None:
        arrays.update(_observation_arrays(state.observations))
    if state.settled is not None:
        arrays.update(_settled_arrays(state.settled))
    return arrays


def _settled_arrays(settled: SettledPast) -> dict[str, np.ndarray]:
    arrays = {"settled_pair_keys": np.asarray(settled.pair_keys, dtype=np.int64),
              "settled_pair_counts": np.asarray(settled.pair_counts, dtype=np.float64)}
    if settled.boundary is not None:
        arrays.update(settled_boundary_states=np.asarray(settled.boundary.states, np.int64),
                      settled_boundary_weights=np.asarray(settled.boundary.weights, np.float64))
    return arrays


def _observation_arrays(observations: MentorObservations) -> dict[str, np.ndarray]:
    rows = np.full((observations.n_frames, FRAME_ROW), np.nan)
    for row, observation in zip(rows, observations.frames()):
        if isinstance(observation, Pose):
            row[:2] = observation.x, observation.y
            if observation.covariance is not None:
                row[2:] = np.ravel(observation.covariance)
        elif observation is not None:
            row[0] = int(observation)
    last = observations.last_step
    return {"observation_lengths": np.array([len(s) for s in observations.segments],
                                            dtype=np.int64),
            "observation_frames": rows,
            "observation_last_step": np.array([_MISSING if last is None else last],
                                              dtype=np.int64)}


def _stream_array(stream: StreamState) -> np.ndarray:
    held = (None, None, None) if stream.held is None else \
        (stream.held.step, stream.held.payload, int(stream.held.restart))
    values = (stream.last_step, stream.last_payload, stream.gaps, stream.lost_steps,
              stream.episodes, stream.jumped_from, *held)
    return np.array([_MISSING if value is None else value for value in values], dtype=np.int64)


# -- decoding (the learner validates the state before it changes) -----------------------------
def _check_format(arrays: dict[str, np.ndarray]) -> None:
    if str(arrays["format"]) != FORMAT:
        raise ValueError(f"not a learner checkpoint (format {str(arrays['format'])!r})")
    if int(arrays["version"]) not in READABLE_VERSIONS:
        raise ValueError(f"checkpoint version {int(arrays['version'])}, this program reads "
                         f"versions {', '.join(map(str, READABLE_VERSIONS))}")


def _decode(arrays: dict[str, np.ndarray]) -> LearnerState:
    saved_settings = json.loads(str(arrays["settings"]))
    scalars = json.loads(str(arrays["scalars"]))
    factored = isinstance(saved_settings, dict) and saved_settings.get("factored")
    factoring = LocationFactoring.from_arrays(
        {k: arrays[f"factoring_{k}"] for k in ("n_masks", "picked", "clearing_location")}) \
        if factored else None
    model = _em_state(arrays, scalars["model"])
    return LearnerState(
        settings=saved_settings, factoring=factoring,
        counts={k[len("counts_"):]: v for k, v in arrays.items() if k.startswith("counts_")},
        mentor_stream=_stream_state(arrays["mentor_stream"], "mentor"),
        observer_stream=_stream_state(arrays["observer_stream"], "observer"),
        rejected=scalars["rejected"], fits=scalars["fits"], rng=scalars["rng"],
        model=model,
        observations=_observations(arrays) if "observation_frames" in arrays else None,
        settled=_settled(arrays, scalars["settled"], model) if "settled" in scalars else None)


def _settled(arrays: dict[str, np.ndarray], saved: dict, model: EMState) -> SettledPast:
    """:func:`_settled_arrays` and the scalars back, with the model's estimate (the learner
    checks the settled past against its observations and sizes)."""
    if not isinstance(saved, dict) or type(saved.get("n_frames")) is not int or \
            not isinstance(saved.get("log_likelihood"), (int, float)):
        raise ValueError("the settled past's scalars are malformed")
    boundary = None
    if "settled_boundary_states" in arrays or "settled_boundary_weights" in arrays:
        boundary = Likelihood(arrays["settled_boundary_states"],
                              arrays["settled_boundary_weights"])
        if boundary.states.ndim != 1 or boundary.states.dtype.kind != "i":
            raise ValueError("the settled past's boundary message is malformed")
    return SettledPast(saved["n_frames"], arrays["settled_pair_keys"],
                       arrays["settled_pair_counts"], float(saved["log_likelihood"]), boundary,
                       model.pi, model.tau)


def _observations(arrays: dict[str, np.ndarray]) -> MentorObservations:
    """:func:`_observation_arrays` back (the learner checks the observations themselves)."""
    lengths, rows, last = (arrays[f"observation_{k}"] for k in ("lengths", "frames",
                                                                 "last_step"))
    if lengths.ndim != 1 or lengths.dtype.kind != "i" or np.any(lengths < 1) or \
            rows.shape != (int(lengths.sum()), FRAME_ROW) or rows.dtype.kind != "f" or \
            last.shape != (1,) or last.dtype.kind != "i" or last[0] < _MISSING:
        raise ValueError("the mentor observations are malformed")
    if np.isinf(rows).any():
        raise ValueError("the mentor observations are malformed")
    frames = []
    for row in rows:
        if np.isnan(row[0]):
            frames.append(None)
        elif np.isnan(row[1]):
            if row[0] != np.floor(row[0]):
                raise ValueError("the mentor observations are malformed")
            frames.append(int(row[0]))
        else:
            covariance = None if np.isnan(row[2:]).all() else row[2:].reshape(2, 2).copy()
            frames.append(Pose(float(row[0]), float(row[1]), covariance))
    observations = MentorObservations()
    starts = np.concatenate([[0], np.cumsum(lengths)])
    observations.segments = [frames[a:b] for a, b in zip(starts[:-1], starts[1:])]
    observations.last_step = None if last[0] == _MISSING else int(last[0])
    return observations


def _stream_state(values: np.ndarray, who: str) -> StreamState:
    if values.shape != (len(_STREAM_FIELDS),) or values.dtype.kind != "i":
        raise ValueError(f"{who} stream state must be {len(_STREAM_FIELDS)} integers")
    last_step, last_payload, gaps, lost_steps, episodes, jumped_from, held_step, held_payload, \
        held_restart = (None if v == _MISSING else int(v) for v in values)
    held = None
    if (held_step, held_payload, held_restart) != (None, None, None):
        if held_restart not in (0, 1) or held_step is None or held_payload is None:
            raise ValueError(f"{who} stream state: the held message is malformed")
        held = Held(held_step, held_payload, bool(held_restart))
    return StreamState(last_step, last_payload, gaps, lost_steps, episodes, jumped_from, held)


def _em_state(arrays: dict[str, np.ndarray], saved: dict) -> EMState:
    shape = arrays["tau_shape"]
    if shape.shape != (3,) or shape.dtype.kind != "i":
        raise ValueError("the dynamics' shape must be 3 integers")
    tau = DynamicsEstimate(*(int(v) for v in shape), arrays["tau_keys"], arrays["tau_values"],
                           arrays["tau_default"])
    return EMState(arrays["pi"], tau, float(saved["log_likelihood"]), float(saved["objective"]),
                   int(saved["n_iter"]), bool(saved["converged"]), float(saved["fit_seconds"]),
                   tuple(float(v) for v in saved["history"]), float(saved["monitor_scale"]))


def _fsync_directory(directory: Path) -> None:
    """Make the rename itself durable (POSIX); a no-op where directories cannot be opened."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
