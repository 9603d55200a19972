"""Learner checkpoints: an :class:`ImitationLearner`'s :meth:`~ImitationLearner.to_state` in one
``.npz`` file.

A restarted ``em_learner`` restores its counts, both stream trackers (so the next message joins
or gaps exactly as it would have), its rejection counters, the number of fits, its random stream
(so the next refit draws the same initialisation) and the current estimate (so it can republish
at once). The file holds plain arrays and JSON text only: it is loaded with
``allow_pickle=False``. This module is the file format; whether a state suits the learner (a file
written for other settings is refused) is :meth:`ImitationLearner.load_state`'s to check.

Writes are atomic: a temporary file in the same directory, fsync, then ``os.replace``; a crash
leaves either the old checkpoint or the new one, never half of one.
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from imitation_ros.domain.mdp import LocationFactoring
from imitation_ros.errors import UserError
from imitation_ros.learning.em import DynamicsEstimate, EMState
from imitation_ros.learning.learner import ImitationLearner, LearnerState, StreamState

FORMAT = "imitation_ros.learner_checkpoint"
VERSION = 1
_STREAM_FIELDS = ("last_step", "last_payload", "gaps", "lost_steps", "episodes")
#: Stands for a stream's None last step and payload (never negative in an accepted message).
_MISSING = -1


def save_checkpoint(learner: ImitationLearner, path: str | Path) -> None:
    """Write ``learner``'s complete state to ``path`` atomically."""
    path = Path(path)
    arrays = _encode(learner.to_state())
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
        if not zipfile.is_zipfile(path):
            raise ValueError("not an npz archive")
        with np.load(path, allow_pickle=False) as npz:
            arrays = {name: npz[name] for name in npz.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise UserError(f"{path}: not a readable checkpoint (corrupted or truncated: "
                        f"{exc})") from None
    try:
        learner.load_state(_decode(arrays))
    except KeyError as exc:
        raise UserError(f"{path}: invalid checkpoint: the entry {exc} is missing") from None
    except (ValueError, TypeError) as exc:
        raise UserError(f"{path}: invalid checkpoint: {exc}") from None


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
        arrays["factoring_location_of_state"] = state.factoring.location_of_state
        arrays["factoring_successor"] = state.factoring.successor
    return arrays


def _stream_array(stream: StreamState) -> np.ndarray:
    return np.array([_MISSING if value is None else value
                     for value in (getattr(stream, name) for name in _STREAM_FIELDS)],
                    dtype=np.int64)


# -- decoding (the learner validates the state before it changes) -----------------------------
def _decode(arrays: dict[str, np.ndarray]) -> LearnerState:
    if str(arrays["format"]) != FORMAT:
        raise ValueError(f"not a learner checkpoint (format {str(arrays['format'])!r})")
    if int(arrays["version"]) != VERSION:
        raise ValueError(f"checkpoint version {int(arrays['version'])}, this program reads "
                         f"version {VERSION}")
    settings = json.loads(str(arrays["settings"]))
    scalars = json.loads(str(arrays["scalars"]))
    factored = isinstance(settings, dict) and settings.get("factored")
    factoring = LocationFactoring(arrays["factoring_location_of_state"],
                                  arrays["factoring_successor"]) if factored else None
    return LearnerState(
        settings=settings, factoring=factoring,
        counts={k[len("counts_"):]: v for k, v in arrays.items() if k.startswith("counts_")},
        mentor_stream=_stream_state(arrays["mentor_stream"], "mentor"),
        observer_stream=_stream_state(arrays["observer_stream"], "observer"),
        rejected=scalars["rejected"], fits=scalars["fits"], rng=scalars["rng"],
        model=_em_state(arrays, scalars["model"]))


def _stream_state(values: np.ndarray, who: str) -> StreamState:
    if values.shape != (len(_STREAM_FIELDS),) or values.dtype.kind != "i":
        raise ValueError(f"{who} stream state must be {len(_STREAM_FIELDS)} integers")
    last_step, last_payload, gaps, lost_steps, episodes = (int(v) for v in values)
    return StreamState(None if last_step == _MISSING else last_step,
                       None if last_payload == _MISSING else last_payload,
                       gaps, lost_steps, episodes)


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
