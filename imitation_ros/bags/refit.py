"""`imitation-ros learn BAG`: refit (tau, pi^m) offline from a recorded bag, without DDS.

The mentor/state (or, for a run whose learner saw the mentor through a sensor, mentor/observation)
and observer/experience messages go, in log-time order, through the same
:class:`~imitation_ros.learning.session.LearnerSession` the live em_learner runs, seeded from
the run's settings in the bag (MCAP metadata record ``imitation_ros/run``), so it refits at the
same points with the same random draws. When the bag holds the learner's diagnostics, the refit
stops at the live learner's last fit and is checked against it (and against the last recorded
learner/policy and learner/dynamics).

No ROS is needed: the messages are decoded from the schemas stored in the bag
(:meth:`~imitation_ros.bags.reader.BagReader.decoder`) and checked by the contract's decoders
in :mod:`imitation_ros.messages`, which the live learner runs too.

A bad message is what it is to the live learner, one rejection counted by kind: one that is no
CDR of its type counts as ``undecodable``, and one larger than the contract's messages can be
is rejected (``bad_layout``) before it is decoded, as decoding builds a Python object per value.
A recorded estimate or diagnostic that breaks the contract is left out of the comparison (and
counted). What makes the whole bag unusable is a UserError: a schema without the contract's
fields, a run config that is not one.
"""

from __future__ import annotations

import math
from pathlib import Path
from dataclasses import asdict
from functools import partial

import numpy as np
from tqdm import tqdm

from imitation_ros import messages
from imitation_ros.settings import ESTIMATE_SETTINGS, OBSERVATION_SETTINGS
from imitation_ros.config import PROTOCOL_PARAMETERS
from imitation_ros.bags.reader import BagError
from imitation_ros.errors import UserError

MENTOR, OBSERVER = messages.MENTOR_STATE, messages.OBSERVER_EXPERIENCE
#: The mentor's stream of a run whose learner saw it through a sensor.
MENTOR_OBSERVATION = messages.MENTOR_OBSERVATION
POLICY, DYNAMICS, DIAGNOSTICS = messages.POLICY, messages.DYNAMICS, messages.DIAGNOSTICS
#: The most bytes of CDR a mentor/state or observer/experience message can take (three or four
#: int64 and a label: about 100).
MAX_STREAM_BYTES = 4096
#: Room beside an estimate's values (8 bytes each) for its layout, and the most bytes of CDR a
#: recorded diagnostics message may take.
LAYOUT_BYTES, MAX_DIAGNOSTICS_BYTES = 64 * 1024, 2 ** 20
#: Estimates recorded in another form than ours are compared as dense arrays up to this size.
DENSE_COMPARE_LIMIT = 10 ** 8


def recorded_config(reader):
    """The RunConfig stored in the bag, or None: metadata.yaml's ``custom_data`` entry
    ``imitation_ros/run``, else the MCAP metadata record of that name (in a bag a SIGKILL left,
    repaired, the record is all there is)."""
    from imitation_ros.bags.format import METADATA_RECORD, RUN_CONFIG_KEY
    from imitation_ros.config import RunConfig
    text = reader.custom_data.get(METADATA_RECORD)
    if text is None:
        text = reader.metadata.get(METADATA_RECORD, {}).get(RUN_CONFIG_KEY)
    return None if text is None else RunConfig.from_json(text)


def run_config_file(path: Path):
    """The RunConfig in a run.json file (as ``imitation-ros launch`` writes it beside the bag)."""
    from imitation_ros.config import MAX_RUN_JSON, RunConfig
    try:
        if path.stat().st_size > MAX_RUN_JSON:
            raise UserError(f"{path}: larger than a run config can be")
        return RunConfig.from_json(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: cannot be read: {exc}") from None
    except UserError as exc:
        raise UserError(f"{path}: {exc}") from None


def run_settings(path, recorded, given: dict, model: str):
    """``(config, live, evaluate)``: the RunConfig to refit ``model`` with, whether it is the
    live learner's (the refit is then checked against its recorded fits) and whether the true
    world is known (errors are then reported against it).

    ``given``: the settings of :data:`ESTIMATE_SETTINGS` and :data:`OBSERVATION_SETTINGS` set on
    the command line (name -> value, None = not given; ``model`` may be "both", ``map_file`` ""
    for the shipped FlagWorld). They replace the ``recorded`` run's own (the refit is then the
    live learner's only if they equal them); a bag without recorded settings (``recorded`` None)
    needs every one of ESTIMATE_SETTINGS given, as a refit with any other value than the live
    learner's is another estimate: a UserError names those missing. Its sensor is the one given
    (the exact mentor/state by default: :func:`refit` names the flags when the bag has only
    frames). Its world (slip, gamma, the observer's epsilon) is unknown: no errors."""
    from dataclasses import replace

    from imitation_ros import settings
    from imitation_ros.config import EMSettings, ProtocolConfig, RunConfig

    if recorded is None:
        missing = [settings.get(name).cli_flag for name in ESTIMATE_SETTINGS
                   if given.get(name) is None]
        if missing:
            raise UserError(
                f"{path}: the bag holds no run settings (no imitation_ros/run in metadata.yaml's "
                f"custom_data nor an MCAP record of that name: rosbags-convert, for one, drops "
                f"both), and learn does not guess them: give --run-config FILE (the run.json "
                f"beside the original bag) or {' '.join(missing)} as the live em_learner ran "
                "(--map '' for the shipped FlagWorld)")
        grid = _grid(given["map_file"])
        em = EMSettings(**{field: given[name] for field, name in _EM_FIELDS.items()})
        # (t_max, slip, gamma, epsilon: not the learner's to know; it does not evaluate here)
        protocol = ProtocolConfig(map_text=grid.text, step=given["refit_every"],
                                  seed=given["seed"], t_max=0, em=em)
        config = RunConfig(protocol, model=model, mode=given["mode"], run=given["run"],
                           map_file=given["map_file"], **_given_sensor(given))
        return config, given["model"] == model, False
    given = {**given, "model": model}
    protocol = recorded.protocol
    if given.get("map_file") is not None:
        protocol = replace(protocol, map_text=_grid(given["map_file"]).text)
    em = replace(protocol.em, **{field: given[name] for field, name in _EM_FIELDS.items()
                                 if given.get(name) is not None})
    protocol = replace(protocol, em=em, **{field: given[name] for field, name in
                                           (("seed", "seed"), ("step", "refit_every"))
                                           if given.get(name) is not None})
    config = replace(recorded, protocol=protocol, **{
        name: given[name] for name in ("model", "mode", "run") if given.get(name) is not None},
        **_given_sensor(given))
    if given.get("map_file") is not None:
        config = replace(config, map_file=given["map_file"])
    return config, config == recorded, True


def _given_sensor(given: dict) -> dict:
    """The RunConfig fields of the sensor settings given on the command line."""
    return {name: given[name] for name in OBSERVATION_SETTINGS if given.get(name) is not None}


def _grid(map_file: str):
    """The map of a ``--map`` value ("" = the shipped FlagWorld)."""
    from imitation_ros.domain.gridmap import flagworld, load_map
    return load_map(map_file) if map_file else flagworld()


#: EMSettings' fields and their settings.
_EM_FIELDS = {path.removeprefix("em."): name for path, name in PROTOCOL_PARAMETERS.items()
              if path.startswith("em.")}


def find_topic(reader, name: str, namespace: str = "") -> str | None:
    """The bag's topic for a contract name (fully qualified in the bag), or None."""
    if namespace:
        wanted = f"/{namespace.strip('/')}/{name}"
        return wanted if wanted in reader.topics else None
    matches = [t for t in reader.topics if t.lstrip("/") == name or t.endswith(f"/{name}")]
    if len(matches) > 1:
        raise UserError(f"the bag has {name} in several namespaces ({', '.join(matches)}): "
                        "choose one with --namespace")
    return matches[0] if matches else None


def refit(reader, config, namespace: str = "", live: bool = True,
          evaluate: bool = True) -> dict:
    """Replay a bag's streams into a LearnerSession with the settings of ``config`` (a
    RunConfig, its model the one fitted); the final estimates and fit report. ``live``: the
    config is the recorded run's, so the refit stops at the live learner's last recorded fit
    and is compared with it; ``evaluate``: report errors against the world ``config`` knows."""
    from imitation_ros.learning.session import LearnerSession

    sensed = config.observation_model != "exact"
    mentor_topic = MENTOR_OBSERVATION if sensed else MENTOR
    topics = {kind: find_topic(reader, name, namespace)
              for kind, name in (("mentor", mentor_topic), ("observer", OBSERVER),
                                 ("policy", POLICY), ("dynamics", DYNAMICS),
                                 ("diagnostics", DIAGNOSTICS))}
    if topics["mentor"] is None:
        frames = not sensed and find_topic(reader, MENTOR_OBSERVATION, namespace) is not None
        raise UserError(f"{reader.path}: no {mentor_topic} topic (it has "
                        f"{', '.join(sorted(reader.topics)) or 'no topics'})" + (
                            f"; for the {MENTOR_OBSERVATION} frames of a learner that saw the "
                            "mentor through a sensor, give --observation, --noise and --dropout "
                            "as it ran" if frames else ""))
    session = LearnerSession(**session_settings(config, evaluate))
    recorded = recorded_outputs(reader, topics, session) if live else {}
    last_fit = recorded["fits"][-1]["fit"] if recorded.get("fits") else None
    streams = {topics["mentor"]: (
        ("mentor", partial(messages.decode_observation, period=config.observation_period),
         session.mentor_frame) if sensed else
        ("mentor", messages.decode_mentor_state, session.mentor))}
    if topics["observer"] is not None:
        streams[topics["observer"]] = ("observer", messages.decode_experience,
                                       session.experience)
    cdr = {topic: reader.decoder(topic) for topic in streams}
    values = session.values()
    total = sum(reader.topics[t].message_count for t in streams)
    for message in tqdm(reader.messages(streams), total=total, desc=f"refit {config.model}",
                        unit="msg", leave=False):
        who, decode, feed = streams[message.topic]
        try:
            feed(contract_value(message, cdr[message.topic], decode, MAX_STREAM_BYTES))
        except messages.ContractError as exc:
            session.reject(who, exc.kind)
        while session.fit_due() and (last_fit is None or session.learner.fits < last_fit):
            values = session.fit()
    learner = session.learner
    result = {
        "seed": config.protocol.seed, "fits": learner.fits,
        "n_states": learner.n_states, "n_actions": learner.n_actions,
        "pi_hat": compact_policy_json(learner.pi_hat),
        "tau_hat": compact_dynamics_json(session.dynamics()),
        "counts": {"n_mentor": learner.stats.n_mentor, "n_observer": learner.stats.n_observer,
                   "n_distinct": learner.stats.n_distinct,
                   **({} if learner.sensor is None else
                      {"n_mentor_frames": learner.observations.n_frames}),
                   "rejected": dict(learner.rejected)},
        "fit_report": values,
    }
    if recorded.get("fits"):
        result["recorded"] = compare(recorded, values, session.policy(), session.dynamics())
    return result


def session_settings(config, evaluate: bool = True) -> dict:
    """LearnerSession's arguments for the run of ``config`` (a RunConfig), as the live
    em_learner builds them; ``evaluate``: with the evaluation against the true world."""
    from imitation_ros.control.mentor import Mentor
    from imitation_ros.learning.evaluation import Evaluation

    protocol = config.protocol
    mdp = protocol.mdp()
    evaluation = (Evaluation(mdp, Mentor.solve(mdp, protocol.value_tol), protocol.epsilon)
                  if evaluate else None)
    return dict(n_states=mdp.n_states, n_actions=mdp.n_actions,
                factoring=mdp.factoring() if config.model == "factored" else None,
                seed=protocol.seed, run=config.run, refit_every=protocol.step, mode=config.mode,
                em_options=asdict(protocol.em), evaluation=evaluation,
                planner=protocol.plan.planner(mdp), sensor=config.sensor(),
                window=config.observation_window)


def contract_value(message, cdr, decode, max_bytes: int):
    """What the contract's ``decode`` makes of a recorded message (CDR bytes, decoded by
    ``cdr`` from the bag's schema), or the ContractError that rejects it; a UserError if the
    schema does not give the contract's fields."""
    if len(message.data) > max_bytes:
        raise messages.ContractError("bad_layout", f"{message.topic}: {len(message.data)} bytes, "
                                                   f"more than the contract's {max_bytes}")
    try:
        msg = cdr(message.data)
    except BagError as exc:
        raise messages.ContractError("undecodable", str(exc)) from None
    try:
        return decode(msg)
    except messages.ContractError:
        raise
    except (AttributeError, TypeError, ValueError, OverflowError) as exc:
        raise UserError(f"{message.topic}: the bag's {message.msgtype} schema does not have "
                        f"the contract's fields ({exc})") from None


def recorded_outputs(reader, topics: dict, session) -> dict:
    """The live learner's fits (diagnostics) and its last published policy and dynamics, of the
    shapes ``session`` fits; ``ignored`` counts the recorded ones that break the contract."""
    n_states, n_actions = session.learner.n_states, session.learner.n_actions
    tau = session.dynamics()
    dynamics_shape = (tau.n_contexts, tau.n_actions, tau.n_outcomes)
    decoders = {
        "policy": (partial(messages.decode_policy, shape=(n_states, n_actions)),
                   8 * (n_states + 1) * (n_actions + 1) + LAYOUT_BYTES),   # compact or dense
        "dynamics": (partial(messages.decode_dynamics, shape=dynamics_shape),   # either layout
                     16 * (2 + math.prod(dynamics_shape[:2]) + math.prod(dynamics_shape)) +
                     LAYOUT_BYTES),
        "diagnostics": (messages.decode_diagnostics, MAX_DIAGNOSTICS_BYTES)}
    out: dict = {"fits": [], "ignored": 0}
    wanted = {topics[k]: k for k in ("policy", "dynamics", "diagnostics") if topics[k]}
    cdr = {topic: reader.decoder(topic) for topic in wanted}
    for message in reader.messages(wanted):
        kind = wanted[message.topic]
        try:
            value = contract_value(message, cdr[message.topic], *decoders[kind])
        except messages.ContractError:
            out["ignored"] += 1
            continue
        if kind == "diagnostics":
            out["fits"] += [v for v in value if _fit_number(v.get("fit")) > 0]
        else:
            out[kind] = value
    return out


def _fit_number(value) -> int:
    """A diagnostics' fit number, 0 for anything but an int (a forged one)."""
    return value if isinstance(value, int) and not isinstance(value, bool) else 0


def compact_policy_json(policy) -> dict:
    """A policy ([S, A] or compact) in the compact form of learner/policy, as plain JSON values:
    the rows that are not uniform, by state (its size follows what was learnt, not S)."""
    compact = messages.CompactPolicy.of(policy)
    return {"n_states": compact.n_states, "default": compact.default.tolist(),
            "states": compact.states.tolist(), "rows": compact.rows.tolist()}


def policy_from_json(values) -> messages.CompactPolicy:
    """:func:`compact_policy_json` back (``.dense()`` is the [S, A] array); the dense [S, A]
    list that ``learn`` wrote before is read too."""
    if isinstance(values, list):
        return messages.CompactPolicy.of(np.asarray(values, dtype=float))
    default = np.asarray(values["default"], dtype=float)
    return messages.CompactPolicy(
        int(values["n_states"]), default, np.asarray(values["states"], dtype=np.int64),
        np.asarray(values["rows"], dtype=float).reshape(-1, len(default)))


def compact_dynamics_json(tau) -> dict:
    """The learner's tau in the compact form of learner/dynamics, as plain JSON values (its
    size follows the counts: a dense [C, A, C] array is too large on a large map)."""
    compact = messages.CompactDynamics.of(tau)
    return {"n_contexts": compact.n_contexts, "n_actions": compact.n_actions,
            "default": compact.default, **{name: getattr(compact, name).tolist() for name in (
                "row_ids", "row_defaults", "keys", "values")}}


def dynamics_from_json(values: dict) -> messages.CompactDynamics:
    """:func:`compact_dynamics_json` back (``.dense()`` is the [C, A, C] array)."""
    return messages.CompactDynamics(
        int(values["n_contexts"]), int(values["n_actions"]), float(values["default"]),
        *(np.asarray(values[name], dtype=np.int64 if name in ("row_ids", "keys") else float)
          for name in ("row_ids", "row_defaults", "keys", "values")))


def compare(recorded: dict, values: dict, pi_hat: np.ndarray, tau_hat) -> dict:
    """How the refit's last fit compares with the live learner's (exact equality)."""
    final = recorded["fits"][-1]
    keys = ("fit", "n_mentor", "n_observer", "log_likelihood", "em_iterations")
    out = {"final_fit": {k: final.get(k) for k in keys},
           "same_fit": all(final.get(k) == values.get(k) for k in keys),
           "ignored": recorded["ignored"]}
    estimates = {"policy": messages.CompactPolicy.of(pi_hat),
                 "dynamics": messages.CompactDynamics.of(tau_hat)}
    for kind, estimate in estimates.items():
        if kind in recorded:
            # the same parts when the learner published it; else (a dense layout) the same array
            same = recorded[kind] == estimate or (
                math.prod(estimate.shape) <= DENSE_COMPARE_LIMIT and
                np.array_equal(recorded[kind].dense(), estimate.dense()))
            out[f"same_{kind}"] = bool(same)
    return out


def describe(model: str, result: dict) -> str:
    report, counts = result["fit_report"], result["counts"]
    mentor = f"{counts['n_mentor_frames']} mentor frames" if "n_mentor_frames" in counts else \
        f"{counts['n_mentor']} mentor"
    lines = [f"{model}: {result['fits']} fits (seed {result['seed']}), "
             f"{mentor} and {counts['n_observer']} observer transitions, "
             f"log-likelihood {report['log_likelihood']:.3f}"]
    if "pi_error" in report:
        lines.append(f"  errors: pi {report['pi_error']:.4f}, tau {report['tau_error']:.4f}")
    if counts["rejected"]:
        lines.append("  rejected: " + ", ".join(f"{kind} {n}" for kind, n in
                                                sorted(counts["rejected"].items())))
    if "recorded" in result:
        rec = result["recorded"]
        same = [k for k in ("same_fit", "same_policy", "same_dynamics") if rec.get(k)]
        differ = [k for k in ("same_fit", "same_policy", "same_dynamics") if rec.get(k) is False]
        lines.append("  equals the live learner's final fit" if not differ else
                     f"  DIFFERS from the live learner's final fit ({', '.join(differ)})")
        if same and differ:
            lines.append(f"  (matching: {', '.join(same)})")
        if rec["ignored"]:
            lines.append(f"  ({rec['ignored']} recorded estimates or diagnostics that break the "
                         "contract left out)")
    return "\n".join(lines)
