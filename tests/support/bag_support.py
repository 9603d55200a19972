"""Helpers for tests of bags: a bag as a live run leaves it, and the `learn` flags of a bag
that lost its settings."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from rclpy.serialization import serialize_message

from imitation_ros import settings
from imitation_ros.bags import BagWriter, type_name_of
from imitation_ros.bags.format import METADATA_RECORD, RUN_CONFIG_KEY, run_custom_data
from imitation_ros.bags.refit import session_settings
from imitation_ros.config import RunConfig
from imitation_ros.experiments.protocol import ImitationRun
from imitation_ros.learning.session import LearnerSession
from imitation_ros.messages import Experience, MentorState
from imitation_ros.ros import contract

#: The topics of a live bag, by kind.
LIVE_TOPICS = {"mentor": "/mentor/state", "observer": "/observer/experience",
               "policy": "/learner/policy", "dynamics": "/learner/dynamics",
               "diagnostics": "/learner/diagnostics"}


def settings_flags(config: RunConfig | None = None,
                   names=(*settings.ESTIMATE_SETTINGS, *settings.OBSERVATION_SETTINGS)
                   ) -> list[str]:
    """The `imitation-ros learn` flags giving every setting of ``names`` (by default every one
    the learner's estimates depend on, its sensor's too), ``config``'s (a run on the shipped
    map) or the table's defaults: what a bag without recorded settings needs."""
    values = {} if config is None else {
        "model": config.model, "mode": config.mode, "seed": config.protocol.seed,
        "run": config.run, "refit_every": config.protocol.step, "map_file": config.map_file,
        "em_n_iter": config.protocol.em.n_iter, "em_tol": config.protocol.em.tol,
        "tau_prior": config.protocol.em.tau_prior, "pi_prior": config.protocol.em.pi_prior,
        "em_init": config.protocol.em.init, "em_warm_start": config.protocol.em.warm_start,
        **{name: getattr(config, name) for name in settings.OBSERVATION_SETTINGS}}
    flags = []
    for name in names:
        setting, value = settings.get(name), values.get(name, settings.default(name))
        if setting.type is bool:    # argparse's --flag / --no-flag
            flags.append(setting.cli_flag if value else "--no-" + setting.cli_flag[2:])
        else:
            flags += [setting.cli_flag, str(value)]
    return flags


#: settings_flags() of the defaults.
DEFAULT_FLAGS = settings_flags()


def protocol_streams(config: RunConfig):
    """The mentor's and the observer's messages of one protocol run (as plain values, in the
    order the bag logs them), from the protocol's own simulators."""
    run = ImitationRun(config.protocol, config.model)
    out = [("mentor", MentorState(0, True, run.mentor_env.state)),
           ("observer", Experience(0, True, run.observer_env.state, -1))]
    for step in range(1, config.protocol.t_max + 1):
        state, _ = run.mentor_step()
        out.append(("mentor", MentorState(step, False, state)))
        state, action, _ = run.observer_step()
        out.append(("observer", Experience(step, False, state, action)))
    return out


def write_live_bag(path: Path, config: RunConfig, bad_at: int | None = None,
                   record: bool = True, custom_data: bool = True, spacing_ns: int = 1,
                   **writer_options):
    """A bag as the recorder leaves it: the run's settings (the MCAP record if ``record``,
    metadata.yaml's custom_data if ``custom_data``), the learner's input streams (at
    ``bad_at`` one mentor/state message breaking the contract) and what a learner fed them
    directly published after each fit, messages ``spacing_ns`` apart (each sent 1 ns before it
    is logged); returns that learner's
    session and its fits. ``writer_options`` go to the BagWriter (chunk size, splits)."""
    session = LearnerSession(**session_settings(config))
    fits = []
    writer_options.setdefault("chunk_size", 4096)
    with BagWriter(path, custom_data=run_custom_data(config.to_json()) if custom_data else None,
                   **writer_options) as writer:
        if record:
            writer.add_metadata(METADATA_RECORD, {RUN_CONFIG_KEY: config.to_json()})
        for topic in LIVE_TOPICS.values():
            spec = contract.TOPICS[topic.lstrip("/")]
            writer.add_topic(topic, type_name_of(spec.msg_type), [spec.qos])
        clock = iter(range(spacing_ns, 10 ** 15, spacing_ns))

        def publish(kind, msg):
            log_time = next(clock)      # (received a nanosecond after it was sent)
            writer.write(LIVE_TOPICS[kind], serialize_message(msg), log_time=log_time,
                         publish_time=log_time - 1)

        for i, (who, value) in enumerate(protocol_streams(config)):
            if i == bad_at:
                bad = contract.encode_mentor_state(1, False, 0)
                bad.layout.dim[0].label = "state"
                publish("mentor", bad)
                session.reject("mentor", "bad_layout")
            if who == "mentor":
                publish(who, contract.encode_mentor_state(*value))
                session.mentor(value)
            else:
                publish(who, contract.encode_experience(*value))
                session.experience(value)
            while session.fit_due():
                fits.append(session.fit())
                publish("policy", contract.encode_policy(session.learner.pi_hat))
                publish("diagnostics", contract.encode_diagnostics("/em_learner", "fit",
                                                                   fits[-1]))
        publish("dynamics", contract.encode_dynamics(session.dynamics()))
    return session, fits


#: rosbags' command-line converter, in the venv.
ROSBAGS_CONVERT = Path(sys.executable).with_name("rosbags-convert")


def rosbags_convert(source: Path, target: Path, *options: str) -> Path:
    """``rosbags-convert --src SOURCE --dst TARGET OPTIONS`` (sqlite3 storage unless the
    options say otherwise); the target."""
    done = subprocess.run([str(ROSBAGS_CONVERT), "--src", str(source), "--dst", str(target),
                           *options], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and target.is_dir(), done.stdout + done.stderr
    return target
