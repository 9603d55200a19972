"""Every setting of imitation_ros, defined once: its type (that of its default), default, range or
choices, meaning, and the nodes that declare it.

Everything else is generated from this table, so it cannot drift:

- the core's configuration dataclasses (:mod:`imitation_ros.config`) take their defaults from
  it and check their values against it;
- every ROS node declares its parameters from it, with descriptors that carry the ranges
  (``integer_range``/``floating_point_range``) and the choices (``additional_constraints``);
- the command-line flags of ``imitation-ros launch`` and the experiments (:func:`add_flag`);
- ``config/imitation.yaml`` and the parameters page of the docs (:func:`params_yaml`,
  :func:`markdown_table`), whose committed copies a test compares with these.

The table imports nothing of the package but its error type and the topic contract's names:
it is the bottom layer.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass

from imitation_ros.errors import UserError
from imitation_ros.messages import TOPIC_NAMES

#: The nodes of a run, in start order (the launcher stops them in reverse).
SYSTEM_NODES = ("recorder", "em_learner", "mentor_tracker", "mentor_sim", "observer_agent")
SIMULATORS = ("mentor_sim", "observer_agent")
RUN_NODES = ("em_learner", *SIMULATORS)
#: The simulated sensor between the mentor and the learner (started unless the observation
#: model is ``exact``).
TRACKER = "mentor_tracker"
#: Every node with parameters (the visualizer and the replayer are not part of a run).
NODES = (*SYSTEM_NODES, "visualizer", "replayer")

#: Largest integer parameter (ROS parameters are int64).
INT_MAX = 2 ** 63 - 1
MODES = ("sync", "free")
MODELS = ("unfactored", "factored")
#: What the observer acts around: pi-hat^m (ParamImit, the paper) or ParamImit+R's plan.
OBSERVER_POLICIES = ("imitate", "plan")
#: How the learner sees the mentor (imitation_ros.domain.sensor): exact states on mentor/state,
#: or a sensor's frames on mentor/observation.
OBSERVATION_MODELS = ("exact", "cell", "location", "pose")
#: The settings the learner's estimates depend on (the rest evaluate them, pace or record the
#: run): what an offline refit (`imitation-ros learn`) must know to equal the live learner.
ESTIMATE_SETTINGS = ("model", "mode", "seed", "run", "refit_every", "map_file", "em_n_iter",
                     "em_tol", "tau_prior", "pi_prior", "em_init", "em_warm_start")
#: The sensor's settings and the learner's window on its frames (the learner's estimates depend
#: on all but the dropout; an offline refit takes them from the run's recorded settings).
OBSERVATION_SETTINGS = ("observation_model", "observation_noise", "observation_dropout",
                        "observation_period", "observation_window")
#: Why a setting is read-only, unless it says otherwise.
FIXED_AT_START = "read once at start-up; restart the node to change it"
_WORLD_FIXED = "the world and the mentor's policy are built from it at start-up"
_RUN_FIXED = "the random streams, the lockstep and the learner are set up from it at start-up"
_MODEL_FIXED = "the learner's counts and model are sized by it at start-up"
_EM_FIXED = "a checkpoint resumes only with the EM options it was written with"
_EPSILON = "observer_agent: from its next estimate (the next phase); em_learner: from its next fit"


class SettingError(UserError, ValueError):
    """A value a setting does not allow (a user error: commands and nodes print it in one
    line)."""


@dataclass(frozen=True)
class Setting:
    """One setting. ``low``/``high`` bound a number (inclusive), ``choices`` a string;
    ``shared`` settings go in the ``/**`` block of the parameter file (every node of a run
    reads them), the others in the block of each node that declares them; ``flag`` is the
    command-line flag where it differs from ``--name-with-dashes``. ``writable`` are the nodes
    on which the setting may change while they run (through the parameter services), and
    ``takes_effect`` says when a change does there; on every other node it is read-only, and
    ``fixed`` says why."""

    name: str
    default: bool | int | float | str | tuple
    help: str
    nodes: tuple[str, ...]
    low: int | float | None = None
    high: int | float | None = None
    choices: tuple[str, ...] = ()
    shared: bool = False
    flag: str = ""
    writable: tuple[str, ...] = ()
    takes_effect: str = ""
    fixed: str = FIXED_AT_START

    @property
    def type(self) -> type:
        return list if isinstance(self.default, tuple) else type(self.default)

    @property
    def cli_flag(self) -> str:
        return self.flag or "--" + self.name.replace("_", "-")

    @property
    def ros_default(self):
        """The default as a ROS parameter value (a string array is a list)."""
        return list(self.default) if isinstance(self.default, tuple) else self.default

    def writable_on(self, node: str) -> bool:
        return node in self.writable

    def run_time(self, node: str) -> str:
        """What a change while ``node`` runs does: when it takes effect, or why it is refused."""
        if self.writable_on(node):
            return f"writable: {self.takes_effect}"
        return f"read-only: {self.fixed}"

    def description(self, node: str) -> str:
        """The parameter's description on ``node`` (its ROS descriptor's): the help, then
        whether and when it can change while the node runs."""
        return f"{self.help} [{self.run_time(node)}]"

    def constraint(self) -> str:
        """The allowed values in words ("" if any value of the type is)."""
        if self.choices:
            return "one of " + ", ".join(self.choices)
        if self.low is not None:
            if self.high in (INT_MAX, math.inf):
                return f">= {_number(self.low)}"
            return f"in [{_number(self.low)}, {_number(self.high)}]"
        return ""

    def check(self, value):
        """``value`` if it is allowed, else a :class:`SettingError` that says what is."""
        if self.choices and value not in self.choices or self.low is not None and (
                isinstance(value, float) and not math.isfinite(value) or
                not self.low <= value <= self.high):
            raise SettingError(f"{self.name} must be {self.constraint()}, got {value!r}")
        return value


def _number(value) -> str:
    return str(value) if isinstance(value, int) else f"{value:g}"


def _s(name, default, help, nodes, low=None, high=None, **kw) -> Setting:
    if low is not None and high is None:
        high = INT_MAX if isinstance(default, int) else math.inf
    return Setting(name, default, help, tuple(nodes), low, high, **kw)


_EVERY_RUN_NODE = RUN_NODES
_WORLD_NODES = RUN_NODES           # the learner reads the world to evaluate
_SEEDED = (*RUN_NODES, TRACKER)    # the tracker draws from its own stream of the run's seed
SETTINGS: tuple[Setting, ...] = (
    # -- the run ----------------------------------------------------------------------------------
    _s("mode", "sync", "sync: lockstep per phase, deterministic (equals the batch protocol); "
       "free: mentor and observer step at `rate` Hz", _EVERY_RUN_NODE, choices=MODES, shared=True,
       fixed=_RUN_FIXED),
    _s("seed", 0, "seed of the run; each component draws from its own stream of it",
       _SEEDED, low=0, shared=True, fixed=_RUN_FIXED),
    _s("run", 0, "run index (a second key of the random streams)", _SEEDED, low=0,
       shared=True, fixed=_RUN_FIXED),
    _s("refit_every", 200, "the learner refits every this many mentor steps (the phase length "
       "in sync mode)", _EVERY_RUN_NODE, low=1, shared=True, flag="--step",
       writable=("em_learner",), takes_effect="free mode, from the next refit on (sync mode "
       "refuses: the simulators' phases would no longer match the learner's)",
       fixed="the simulators' sync-mode phases must stay those of the learner; free mode does "
       "not use it here"),
    # -- the world --------------------------------------------------------------------------------
    _s("map_file", "", "ASCII map file; empty = the shipped FlagWorld", _SEEDED, shared=True,
       flag="--map", fixed=_WORLD_FIXED),
    _s("slip", 0.1, "probability of a perpendicular move (half to each side)", _WORLD_NODES,
       low=0.0, high=1.0, shared=True, fixed=_WORLD_FIXED),
    _s("gamma", 0.99, "discount factor", _WORLD_NODES, low=0.0, high=0.9999, shared=True,
       fixed=_WORLD_FIXED),
    _s("value_tol", 1e-10, "value-iteration tolerance for the mentor's policy (and the "
       "learner's evaluation)", ("em_learner", "mentor_sim"), low=1e-15, high=1.0, shared=True,
       fixed=_WORLD_FIXED),
    # -- the observer's exploration (the learner evaluates the observer's policy with it) ---------
    _s("epsilon_start", 1.0, "epsilon at the observer's first step",
       ("em_learner", "observer_agent"), low=0.0, high=1.0, shared=True,
       writable=("em_learner", "observer_agent"), takes_effect=_EPSILON),
    _s("epsilon_end", 0.05, "the floor epsilon decays to", ("em_learner", "observer_agent"),
       low=0.0, high=1.0, shared=True, writable=("em_learner", "observer_agent"),
       takes_effect=_EPSILON),
    _s("epsilon_half_life", 1000.0, "observer steps over which epsilon halves",
       ("em_learner", "observer_agent"), low=1e-6, shared=True,
       writable=("em_learner", "observer_agent"), takes_effect=_EPSILON),
    # -- the simulators' pacing -------------------------------------------------------------------
    _s("t_max", 5000, "steps to simulate, then idle (0 = no limit)", SIMULATORS, low=0),
    _s("rate", 500.0, "steps per second in free mode", SIMULATORS, low=0.01, high=1e6,
       writable=SIMULATORS, takes_effect="free mode, from the next step (sync mode refuses: "
       "the learner's estimates pace it)"),
    _s("min_subscribers", 1, "publish nothing until this many subscribers match the node's "
       "stream (mentor/state, observer/experience: the learner, a recorder), so none misses the "
       "start", SIMULATORS, low=0, high=1000),
    _s("wait_for_learner", True, "free mode: start once the learner's first estimate arrives "
       "(sync mode always waits for it)", SIMULATORS),
    _s("resend_after", 5.0, "sync mode: seconds without the learner's next estimate after a "
       "phase, then the phase's last message is sent again (it may have been lost); 0 = never",
       SIMULATORS, low=0.0, high=3600.0),
    _s("stale_after", 5.0, "a stream silent this many seconds while more is due is reported "
       "stopped (ERROR on /diagnostics): the learner's mentor/state and observer/experience, a "
       "sync-mode simulator's learner/policy, the tracker's mentor/state", _SEEDED, low=0.1,
       high=86400.0, shared=True),
    _s("exit_at_t_max", False, "exit (0) at t_max: in sync mode once the learner has answered "
       "the last phase, in free mode once the last step is acknowledged (the learner took it); "
       "a launched run ends when the simulators do", SIMULATORS),
    # -- the learner ------------------------------------------------------------------------------
    _s("min_subscribers", 0, "publish the first estimate once this many subscribers match "
       "learner/diagnostics (a recorder, a monitor), so none misses the first fit's status; "
       "0 = at once (learner/policy is latched: late subscribers get it anyway)",
       ("em_learner",), low=0, high=1000),
    _s("model", "unfactored", "unfactored: tau over full states; factored: tau over locations "
       "with the flags' deterministic CPT", ("em_learner",), choices=MODELS, fixed=_MODEL_FIXED),
    _s("n_states", 0, "number of states; 0 = from map_file", ("em_learner",), low=0,
       fixed=_MODEL_FIXED),
    _s("n_actions", 4, "number of actions", ("em_learner",), low=1, high=1024,
       fixed=_MODEL_FIXED),
    _s("factoring_file", "", "factored model: JSON of LocationFactoring.to_dict; empty = "
       "derived from map_file", ("em_learner",), fixed=_MODEL_FIXED),
    _s("observer_policy", "imitate", "what learner/policy carries for the observer to act "
       "around: imitate = pi-hat^m (ParamImit); plan = ParamImit+R, the optimal policy of the "
       "learned tau-hat and the observer's own rewards, optimistic on the mentor's untried "
       "actions (docs/model.md)", ("em_learner",), choices=OBSERVER_POLICIES),
    _s("plan_known", 3.0, "plan: the observer's own transitions a row needs to be planned on "
       "(as its own counts); fewer: a self-loop, worth r_max on the mentor's support",
       ("em_learner",), low=0.0, high=1e9),
    _s("plan_support", 10, "plan: a state the mentor left this many times is on its support "
       "(its pi-hat^m actions are optimistic until the observer tried them)", ("em_learner",),
       low=1),
    _s("em_n_iter", 2000, "at most this many EM iterations per fit", ("em_learner",), low=1,
       high=1_000_000, flag="--n-iter", fixed=_EM_FIXED),
    _s("em_tol", 1e-6, "EM stops when the objective per transition improves by less than this",
       ("em_learner",), low=0.0, high=1.0, flag="--tol", fixed=_EM_FIXED),
    _s("tau_prior", 1e-3, "Dirichlet pseudo-count per outcome of tau", ("em_learner",), low=0.0,
       high=1e6, fixed=_EM_FIXED),
    _s("pi_prior", 1e-2, "Dirichlet pseudo-count per action of pi^m", ("em_learner",), low=0.0,
       high=1e6, fixed=_EM_FIXED),
    _s("em_init", "random", "random or prior initialisation of each fit", ("em_learner",),
       choices=("random", "prior"), fixed=_EM_FIXED),
    _s("em_warm_start", True, "each refit also runs EM from the previous fit's estimate and "
       "keeps the fit with the higher log posterior", ("em_learner",), fixed=_EM_FIXED),
    _s("dynamics_every", 0, "publish learner/dynamics every this many fits too (0 = only at "
       "shutdown; unfactored it is S x A x S doubles)", ("em_learner",), low=0,
       writable=("em_learner",), takes_effect="from the next fit on"),
    _s("evaluate", False, "report errors against the true world (map_file, slip, gamma) and the "
       "observer's epsilon schedule", ("em_learner",), writable=("em_learner",),
       takes_effect="from the next fit on (turning it on builds the true world first and is "
       "refused if it does not match the learner's sizes)"),
    _s("max_step_jump", 100_000, "a stream's step counter is believed this many steps ahead of "
       "its last step (of 0 before its first message) at most: a bigger jump is rejected "
       "(`step_jump`) and never adopted, so one forged step cannot push a stream out of reach",
       ("em_learner",), low=1),
    _s("checkpoint_path", "", "learner checkpoint (.npz): resumed from at start if it exists, "
       "written atomically every checkpoint_every fits and at shutdown; empty = none",
       ("em_learner",)),
    _s("checkpoint_every", 1, "write the checkpoint every this many fits (0 = only at shutdown)",
       ("em_learner",), low=0),
    # -- the mentor seen through a sensor (mentor_tracker and the learner) -------------------------
    _s("observation_model", "exact", "how the learner sees the mentor: exact = its states on "
       "mentor/state; cell (noisy cell, flags seen), location (noisy cell, flags hidden) or pose "
       "(x, y with Gaussian noise, flags hidden) = a sensor's frames on mentor/observation "
       "(docs/noise.md)", ("em_learner", TRACKER), choices=OBSERVATION_MODELS, shared=True,
       flag="--observation", fixed=_MODEL_FIXED),
    _s("observation_noise", 0.0, "the sensor's noise: rho (the chance of reporting a "
       "neighbouring cell) for cell and location, sigma (cells) for pose", ("em_learner", TRACKER),
       low=0.0, high=1e3, shared=True, flag="--noise", fixed=_MODEL_FIXED),
    _s("observation_dropout", 0.0, "the chance that the sensor misses a frame (published as "
       "not detected, a step the learner knows nothing of)", ("em_learner", TRACKER), low=0.0,
       high=1.0, shared=True, flag="--dropout", fixed=_MODEL_FIXED),
    _s("observation_period", 1.0, "seconds per step of mentor/observation's stamps: a frame's "
       "step is its stamp / observation_period (the tracker stamps step t at t x this)",
       ("em_learner", TRACKER), low=1e-9, high=1e6, shared=True, fixed=_MODEL_FIXED),
    _s("observation_window", 0, "with a sensor, each refit smooths only the mentor's last this "
       "many frames, the older ones settled once with the estimate of the refit before (each "
       "refit's cost bounded, its estimate less accurate: docs/noise.md); 0 = every refit "
       "smooths every frame; refused with the exact observation model", ("em_learner",), low=0,
       flag="--window", fixed="a checkpoint resumes only with the window it was written with"),
    _s("min_subscribers", 1, "relay nothing until this many subscribers match "
       "mentor/observation (the learner, a recorder); mentor/state is queued meanwhile",
       (TRACKER,), low=0, high=1000),
    # -- the recorder -----------------------------------------------------------------------------
    _s("topics", TOPIC_NAMES, "topics to record; relative names resolve in the node's "
       "namespace (default: every topic of the contract)", ("recorder",)),
    _s("bag", "", "bag directory to create (a relative one is made absolute); empty = "
       "bags/rosbag2_DATE-TIME", ("recorder",)),
    # (at most half the readers' chunk limit, bags.format.MAX_CHUNK_BYTES: a chunk exceeds
    # its size by up to one message)
    _s("chunk_size", 768 * 1024, "MCAP chunk size in bytes (uncompressed)", ("recorder",),
       low=1, high=2 ** 27),
    _s("chunk_seconds", 1.0, "close the open chunk and flush the file at least this often, so "
       "that a SIGKILL loses at most this many seconds of messages; 0 = by chunk_size only",
       ("recorder",), low=0.0, high=3600.0),
    _s("max_bag_size", 0, "split the bag: once an MCAP file holds this many bytes, the next "
       "message starts the next file (`<bag>_1.mcap`, ...), as `ros2 bag record --max-bag-size`;"
       " 0 = one file", ("recorder",), low=0),
    _s("max_bag_duration", 0.0, "split the bag: a message received more than this many seconds "
       "after the first of its file starts the next file, as `ros2 bag record "
       "--max-bag-duration`; 0 = no split by time", ("recorder",), low=0.0, high=1e9),
    _s("max_total_size", 0, "stop recording once the bag's files hold this many bytes "
       "together: the bag is closed, the node keeps running; 0 = no limit", ("recorder",),
       low=0),
    _s("compression", "none", "chunk compression: none (rosbag2's default) or zstd",
       ("recorder",), choices=("none", "zstd")),
    _s("run_config", "", "the run's settings (JSON), kept in the bag for offline refits: in "
       "metadata.yaml's custom_data and the MCAP metadata record, both named imitation_ros/run",
       ("recorder",)),
    _s("depth", 10000, "queue depth of every subscription (at least the contract's)",
       ("recorder",), low=1, high=1_000_000),
    _s("discovery_period", 0.5, "seconds between looks for publishers of topics outside the "
       "contract", ("recorder",), low=0.01, high=3600.0),
    _s("drain_timeout", 2.0, "at shutdown, seconds to keep taking queued messages",
       ("recorder",), low=0.0, high=3600.0),
    # -- the visualizer ---------------------------------------------------------------------------
    _s("flag_mask", -1, "flag set whose greedy actions the arrows show (bit i = flag i held); "
       "-1 = the set the mentor holds now", ("visualizer",), low=-1, flag="--flags"),
    _s("trail_length", 200, "poses in each of the mentor's and the observer's trails (0 = no "
       "trails)", ("visualizer",), low=0, high=100_000, flag="--trail"),
    _s("marker_rate", 10.0, "most learner/policy_markers per second (sent only when something "
       "changed)", ("visualizer",), low=0.1, high=1000.0),
    # -- the replayer -----------------------------------------------------------------------------
    _s("bag", "", "the bag to replay (a rosbag2 directory or an .mcap file)", ("replayer",)),
    _s("rate", 1.0, "speed-up of the recorded timing; 0 = as fast as the subscribers "
       "acknowledge", ("replayer",), low=0.0, high=1e6),
    _s("min_subscribers", 0, "before the first message, wait until this many subscribers match "
       "every replayed topic", ("replayer",), low=0, high=1000),
    _s("wait_timeout", 30.0, "seconds to wait for subscribers or acknowledgements before giving "
       "up (exit 2)", ("replayer",), low=0.0, high=86400.0),
    _s("depth", 1000, "publisher depth where the recording does not say (DDS does not announce "
       "history depth)", ("replayer",), low=1, high=1_000_000),
    _s("clock", 0.0, "publish /clock (rosgraph_msgs/Clock) this many times a second with the "
       "bag's time at the replayed position, as `ros2 bag play --clock` does, for nodes run with "
       "use_sim_time; 0 = no /clock", ("replayer",), low=0.0, high=10000.0),
    _s("max_chunk_bytes", 256 * 2 ** 20, "the most decompressed chunk data read from the bag "
       "at once; a bag with larger chunks is refused (as the commands do unless "
       "IMITATION_ROS_MAX_CHUNK_BYTES says otherwise)", ("replayer",), low=1),
)


def _index() -> dict[tuple[str, str], Setting]:
    index = {}
    for setting in SETTINGS:
        for node in setting.nodes:
            if (node, setting.name) in index:
                raise AssertionError(f"{node} declares {setting.name} twice")
            index[node, setting.name] = setting
    return index


_BY_NODE = _index()


def get(name: str, node: str = "em_learner") -> Setting:
    """The setting ``name`` as ``node`` declares it (by default the learner's, else the run
    nodes' meaning)."""
    for candidate in (node, *RUN_NODES, "recorder"):
        if (candidate, name) in _BY_NODE:
            return _BY_NODE[candidate, name]
    raise KeyError(name)


def default(name: str, node: str = "em_learner"):
    return get(name, node).default


def for_node(node: str) -> tuple[Setting, ...]:
    """The settings ``node`` declares, in table order."""
    if node not in NODES:
        raise KeyError(node)
    return tuple(s for s in SETTINGS if node in s.nodes)


# -- command-line flags ------------------------------------------------------------------------
def _parser_type(setting: Setting):
    kind = setting.type

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {kind.__name__}, got {text!r}") from None
        try:
            return setting.check(value)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    parse.__name__ = kind.__name__     # argparse names the type in its messages
    return parse


def add_flag(parser: argparse.ArgumentParser, name: str, node: str = "em_learner",
             **overrides) -> None:
    """Add the flag of setting ``name`` (type, default, range and help from the table);
    ``overrides`` replace argparse keywords (e.g. ``choices`` with an extra one)."""
    setting = get(name, node)
    shown = overrides.get("default", setting.default)
    kwargs: dict = {"default": setting.default,
                    "help": f"{setting.help} (default {shown!r})".replace("%", "%%")}
    if setting.type is bool:
        kwargs["action"] = argparse.BooleanOptionalAction
    elif setting.choices:
        kwargs["choices"] = setting.choices
    else:
        kwargs["type"] = _parser_type(setting)
    kwargs.update(overrides)
    parser.add_argument(setting.cli_flag, dest=name, **kwargs)


# -- the parameter file and the docs ------------------------------------------------------------
def params_yaml() -> str:
    """config/imitation.yaml: the defaults of every node of a run, all under ``/**``.

    One wildcard block matches a node in any namespace and under any name, and ``-p`` (a
    wildcard too, applied after parameter files) overrides it. The system's nodes share no
    parameter name with two meanings, so one block serves them all (the replayer, whose
    ``rate``, ``depth`` and ``min_subscribers`` mean other things, is not part of a run); a
    name whose default differs between them (:func:`per_node_defaults`) is left to each node's
    own default, and a comment says so: in the block it would be one node's value for all."""
    lines = ["# Parameters of the imitation_ros nodes, generated from imitation_ros/settings.py",
             "# (ros2 run imitation_ros NODE --ros-args --params-file config/imitation.yaml).",
             "# `/**` matches every node in any namespace; `-p name:=value` overrides it.",
             "/**:", "  ros__parameters:"]
    split = per_node_defaults()
    for name, defaults in split.items():
        lines.append(f"    # {name}: each node's own default ("
                     + ", ".join(f"{node} {value!r}" for node, value in defaults.items()) + ")")
    written: set[str] = set(split)
    for node in ("run", *SYSTEM_NODES):
        block = [s for s in SETTINGS if s.name not in written and
                 (s.shared if node == "run" else node in s.nodes)]
        if block:
            lines.append(f"    # {'every node of a run' if node == 'run' else node}")
            lines += [_yaml_line(s) for s in block]
            written.update(s.name for s in block)
    return "\n".join(lines) + "\n"


def per_node_defaults() -> dict[str, dict[str, object]]:
    """The settings whose default differs between the nodes of a run: name -> {node: default}."""
    split = {}
    for name in dict.fromkeys(s.name for s in SETTINGS):
        defaults = {node: _BY_NODE[node, name].ros_default for node in SYSTEM_NODES
                    if (node, name) in _BY_NODE}
        if len({json.dumps(value) for value in defaults.values()}) > 1:
            split[name] = defaults
    return split


def _yaml_line(setting: Setting) -> str:
    value = setting.ros_default
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, float):
        # YAML reads 1e-10 as a string: the mantissa needs its point
        mantissa, e, exponent = repr(value).partition("e")
        text = (mantissa if "." in mantissa else mantissa + ".0") + e + exponent
    else:
        text = json.dumps(value)
    return f"    {setting.name}: {text}"


def markdown_table(nodes=NODES) -> str:
    """The parameters of ``nodes`` as a Markdown table (docs/ros.md holds this)."""
    rows = ["| parameter | nodes | type | default | allowed | meaning | while running |",
            "|---|---|---|---|---|---|---|"]
    for s in SETTINGS:
        used = [n for n in s.nodes if n in nodes]
        if used:
            rows.append(f"| `{s.name}` | {', '.join(used)} | {s.type.__name__} | "
                        f"`{s.ros_default!r}` | {s.constraint() or '-'} | {s.help} | "
                        f"{_run_time_cell(s, used)} |")
    return "\n".join(rows)


def _run_time_cell(setting: Setting, nodes: list[str]) -> str:
    """Where ``setting`` is writable and when a change takes effect, else why it is not (the
    common reason, FIXED_AT_START, is said once above the table)."""
    fixed = "read-only" + ("" if setting.fixed == FIXED_AT_START else f": {setting.fixed}")
    writable = [n for n in nodes if setting.writable_on(n)]
    if not writable:
        return fixed
    cell = f"**writable** on {', '.join(writable)}: {setting.takes_effect}"
    rest = [n for n in nodes if n not in writable]
    return cell + (f"; {fixed} on {', '.join(rest)}" if rest else "")
