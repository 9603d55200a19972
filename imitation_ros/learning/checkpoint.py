"""Learner checkpoints: everything an :class:`ImitationLearner` knows, in one ``.npz`` file.

A restarted ``em_learner`` restores its counts, both stream trackers (so the next message joins
or gaps exactly as it would have), its rejection counters, the number of fits, its random stream
(so the next refit draws the same initialisation) and the current estimate (so it can republish
at once). The file holds plain arrays and JSON text only: it is loaded with
``allow_pickle=False``, and a file written for other settings is refused.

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

from imitation_ros.errors import UserError
from imitation_ros.learning.em import ConvergenceMonitor, DynamicsEstimate, ImitationEM
from imitation_ros.learning.learner import ImitationLearner, StreamTracker
from imitation_ros.learning.statistics import TransitionCounts

FORMAT = "imitation_ros.learner_checkpoint"
VERSION = 1
_STREAM_FIELDS = ("last_step", "last_payload", "gaps", "lost_steps", "episodes")


def save_checkpoint(learner: ImitationLearner, path: str | Path) -> None:
    """Write ``learner``'s complete state to ``path`` atomically."""
    path = Path(path)
    arrays = _learner_arrays(learner)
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
        state = _decode(learner, arrays)
    except KeyError as exc:
        raise UserError(f"{path}: invalid checkpoint: the entry {exc} is missing") from None
    except (ValueError, TypeError) as exc:
        raise UserError(f"{path}: invalid checkpoint: {exc}") from None
    stats, streams, rng_state, model, scalars = state
    learner.stats = stats
    learner.mentor_stream, learner.observer_stream = streams
    learner.rng.bit_generator.state = rng_state
    learner.model = model
    learner.rejected.clear()
    learner.rejected.update(scalars["rejected"])
    learner.fits = scalars["fits"]


# -- encoding ---------------------------------------------------------------------------------
def _settings(learner: ImitationLearner) -> dict:
    return {"n_states": learner.n_states, "n_actions": learner.n_actions,
            "factored": learner.factoring is not None,
            **{f"em.{name}": value for name, value in learner.em_options.items()}}


def _learner_arrays(learner: ImitationLearner) -> dict[str, np.ndarray]:
    model, monitor = learner.model, learner.model.monitor_
    tau = model.tau_
    scalars = {
        "rejected": dict(learner.rejected), "fits": learner.fits,
        "rng": learner.rng.bit_generator.state,
        "model": {"log_likelihood": model.log_likelihood_, "objective": model.objective_,
                  "n_iter": model.n_iter_, "converged": bool(model.converged_),
                  "fit_seconds": model.fit_seconds_, "history": monitor.history,
                  "monitor_iter": monitor.iter, "monitor_scale": monitor.scale},
    }
    arrays = {
        "format": np.array(FORMAT), "version": np.array(VERSION),
        "settings": np.array(json.dumps(_settings(learner), sort_keys=True)),
        "scalars": np.array(json.dumps(scalars)),
        "mentor_stream": _stream_array(learner.mentor_stream),
        "observer_stream": _stream_array(learner.observer_stream),
        "pi": model.pi_, "tau_shape": np.array([tau.n_contexts, tau.n_actions, tau.n_outcomes]),
        "tau_keys": tau.keys, "tau_values": tau.values, "tau_default": tau.default,
    }
    arrays.update({f"counts_{k}": v for k, v in learner.stats.to_arrays().items()})
    if learner.factoring is not None:
        arrays["factoring_location_of_state"] = learner.factoring.location_of_state
        arrays["factoring_successor"] = learner.factoring.successor
    return arrays


def _stream_array(stream: StreamTracker) -> np.ndarray:
    missing = -1   # steps and states are never negative in an accepted message
    values = [missing if stream.last_step is None else stream.last_step,
              missing if stream.last_payload is None else stream.last_payload,
              stream.gaps, stream.lost_steps, stream.episodes]
    return np.array(values, dtype=np.int64)


# -- decoding (validates everything before the learner is touched) ----------------------------
def _decode(learner: ImitationLearner, arrays: dict[str, np.ndarray]):
    if str(arrays["format"]) != FORMAT:
        raise ValueError(f"not a learner checkpoint (format {str(arrays['format'])!r})")
    if int(arrays["version"]) != VERSION:
        raise ValueError(f"checkpoint version {int(arrays['version'])}, this program reads "
                         f"version {VERSION}")
    _check_settings(learner, json.loads(str(arrays["settings"])), arrays)
    scalars = json.loads(str(arrays["scalars"]))
    stats = TransitionCounts.from_arrays(
        {k[len("counts_"):]: v for k, v in arrays.items() if k.startswith("counts_")})
    if (stats.n_states, stats.n_actions) != (learner.n_states, learner.n_actions):
        raise ValueError("the counts are for another state or action space")
    streams = tuple(_stream_tracker(arrays[f"{who}_stream"], who, learner.n_states)
                    for who in ("mentor", "observer"))
    rng_state = _checked_rng_state(learner.rng, scalars["rng"])
    model = _fitted_model(learner, arrays, scalars["model"])
    rejected = scalars["rejected"]
    if not all(isinstance(k, str) and isinstance(v, int) and v >= 0
               for k, v in rejected.items()):
        raise ValueError("rejection counters must be non-negative integers")
    if not isinstance(scalars["fits"], int) or scalars["fits"] < 0:
        raise ValueError("the fit count must be a non-negative integer")
    return stats, streams, rng_state, model, scalars


def _check_settings(learner: ImitationLearner, saved: dict, arrays) -> None:
    # round-trip through JSON so that tuples and lists, ints and floats compare as stored
    current = json.loads(json.dumps(_settings(learner)))
    differing = sorted(k for k in current.keys() | saved.keys() if current.get(k) != saved.get(k))
    if differing:
        described = "; ".join(f"{k}: checkpoint {saved.get(k)!r}, learner {current.get(k)!r}"
                              for k in differing)
        raise ValueError(f"written for other settings ({described})")
    if learner.factoring is not None:
        for name in ("location_of_state", "successor"):
            if not np.array_equal(arrays[f"factoring_{name}"], getattr(learner.factoring, name)):
                raise ValueError(f"written for another factoring ({name} differs)")


def _stream_tracker(values: np.ndarray, who: str, n_states: int) -> StreamTracker:
    if values.shape != (len(_STREAM_FIELDS),) or values.dtype.kind != "i":
        raise ValueError(f"{who} stream state must be {len(_STREAM_FIELDS)} integers")
    last_step, last_payload, gaps, lost_steps, episodes = (int(v) for v in values)
    if last_step < -1 or not -1 <= last_payload < n_states or min(gaps, lost_steps,
                                                                  episodes) < 0:
        raise ValueError(f"{who} stream state is out of range")
    if (last_step == -1) != (last_payload == -1):
        raise ValueError(f"{who} stream state is inconsistent")
    stream = StreamTracker()
    if last_step >= 0:
        stream.last_step, stream.last_payload = last_step, last_payload
    stream.gaps, stream.lost_steps, stream.episodes = gaps, lost_steps, episodes
    return stream


def _checked_rng_state(rng: np.random.Generator, state: dict) -> dict:
    kind = type(rng.bit_generator)
    if state.get("bit_generator") != kind.__name__:
        raise ValueError(f"random stream of type {state.get('bit_generator')!r}, the learner "
                         f"uses {kind.__name__}")
    kind().state = state   # raises on a malformed state, without touching the learner's stream
    return state


def _fitted_model(learner: ImitationLearner, arrays, saved: dict) -> ImitationEM:
    """An estimator carrying the saved fit, as if it had just run ``fit``."""
    S, A = learner.n_states, learner.n_actions
    C = S if learner.factoring is None else learner.factoring.n_locations
    pi = np.asarray(arrays["pi"], dtype=np.float64)
    keys = np.asarray(arrays["tau_keys"])
    values = np.asarray(arrays["tau_values"], dtype=np.float64)
    default = np.asarray(arrays["tau_default"], dtype=np.float64)
    if pi.shape != (S, A) or not np.all(np.isfinite(pi)):
        raise ValueError(f"the policy must be finite [{S}, {A}], got shape {pi.shape}")
    if [int(v) for v in arrays["tau_shape"]] != [C, A, C] or default.shape != (C, A):
        raise ValueError(f"the dynamics must be [{C}, {A}, {C}]")
    if keys.dtype.kind != "i" or keys.ndim != 1 or values.shape != keys.shape or \
            np.any(np.diff(keys) <= 0) or (keys.size and not 0 <= keys[0] <= keys[-1] < C * A * C):
        raise ValueError("the dynamics' keys are malformed")
    model = learner._estimator(random_state=None)
    model.pi_ = pi
    model.tau_ = DynamicsEstimate(C, A, C, keys.astype(np.int64), values, default)
    model.log_likelihood_, model.objective_ = float(saved["log_likelihood"]), \
        float(saved["objective"])
    model.n_iter_, model.converged_ = int(saved["n_iter"]), bool(saved["converged"])
    model.fit_seconds_ = float(saved["fit_seconds"])
    model.monitor_ = ConvergenceMonitor(model.tol, model.n_iter, scale=saved["monitor_scale"])
    model.monitor_.history = [float(v) for v in saved["history"]]
    model.monitor_.iter = int(saved["monitor_iter"])
    return model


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
