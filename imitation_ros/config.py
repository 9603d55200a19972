"""The configuration of a run, as the core uses it: the batch protocol's settings
(:class:`ProtocolConfig`, with its :class:`EMSettings`) and a ROS run's (:class:`RunConfig`).

Defaults and allowed values come from :mod:`imitation_ros.settings`; :data:`PROTOCOL_PARAMETERS`
maps each field to its setting, which makes a RunConfig's ROS parameters and lets a bad value
fail with the setting's name. ``imitation-ros launch`` keeps the RunConfig as JSON with its bag
(``run.json`` and the bag's MCAP metadata record, see :mod:`imitation_ros.bags.format`) so an
offline refit knows the seed, model, mode and schedule. No rclpy here.
"""

from __future__ import annotations

import json
import re
from dataclasses import asdict, dataclass, field

import numpy as np

from imitation_ros import settings
from imitation_ros.control.exploration import EpsilonSchedule
from imitation_ros.domain.gridmap import GridMap, flagworld, parse_map
from imitation_ros.domain.mdp import FlagWorldMDP
from imitation_ros.domain.sensor import Sensor, make_sensor
from imitation_ros.errors import UserError
from imitation_ros.learning.reward_informed import RewardInformedPlanner

MODELS = settings.MODELS
MODES = settings.MODES

#: ProtocolConfig field (dotted for nested ones) -> the setting that defines it.
PROTOCOL_PARAMETERS = {
    "seed": "seed", "step": "refit_every", "t_max": "t_max", "slip": "slip", "gamma": "gamma",
    "value_tol": "value_tol", "epsilon.start": "epsilon_start", "epsilon.end": "epsilon_end",
    "epsilon.half_life": "epsilon_half_life", "em.n_iter": "em_n_iter", "em.tol": "em_tol",
    "em.tau_prior": "tau_prior", "em.pi_prior": "pi_prior", "em.init": "em_init",
    "em.warm_start": "em_warm_start",
    "plan.policy": "observer_policy", "plan.m_known": "plan_known",
    "plan.support_visits": "plan_support",
}


def _default(name: str):
    return field(default=settings.default(name))


def _from_parameters(cls, prefix: str, params):
    """A ``cls`` whose fields are the PROTOCOL_PARAMETERS ``prefix.field`` taken from ``params``
    (any object with the settings as attributes, such as a node's declared parameters)."""
    fields = {path.split(".", 1)[1]: getattr(params, name)
              for path, name in PROTOCOL_PARAMETERS.items() if path.startswith(prefix + ".")}
    return cls(**fields)


def epsilon_schedule(params) -> EpsilonSchedule:
    """The observer's schedule from the ``epsilon_*`` settings in ``params``."""
    return _from_parameters(EpsilonSchedule, "epsilon", params)


def em_settings(params) -> "EMSettings":
    """The EM options from the ``em_*``/prior settings in ``params``."""
    return _from_parameters(EMSettings, "em", params)


@dataclass(frozen=True)
class EMSettings:
    """The options of :class:`~imitation_ros.learning.em.ImitationEM` (its keyword names)."""

    n_iter: int = _default("em_n_iter")
    tol: float = _default("em_tol")
    tau_prior: float = _default("tau_prior")
    pi_prior: float = _default("pi_prior")
    init: str = _default("em_init")
    warm_start: bool = _default("em_warm_start")

    def __post_init__(self):
        _check_fields(self, "em")


def _check_fields(group, prefix: str) -> None:
    """Check every field of a settings group against its setting (``prefix.field``)."""
    for name, value in asdict(group).items():
        settings.get(PROTOCOL_PARAMETERS[f"{prefix}.{name}"]).check(value)


def plan_settings(params) -> "PlanSettings":
    """The observer-policy options from the ``observer_policy``/``plan_*`` settings."""
    return _from_parameters(PlanSettings, "plan", params)


@dataclass(frozen=True)
class PlanSettings:
    """What the observer acts around (``policy``) and ParamImit+R's options (the keywords of
    :class:`~imitation_ros.learning.reward_informed.RewardInformedPlanner`)."""

    policy: str = _default("observer_policy")
    m_known: float = _default("plan_known")
    support_visits: int = _default("plan_support")

    def __post_init__(self):
        _check_fields(self, "plan")

    def planner(self, mdp: FlagWorldMDP) -> RewardInformedPlanner | None:
        """ParamImit+R's planner (None for ParamImit): the observer's rewards are the world's
        R(s, a), read where it has tried (s, a)."""
        if self.policy != "plan":
            return None
        return RewardInformedPlanner(mdp.rewards, mdp.gamma, m_known=self.m_known,
                                     support_visits=self.support_visits)


@dataclass(frozen=True)
class ProtocolConfig:
    """Every setting of a run of the batch protocol; ``map_text`` is the map itself, so results
    carry it."""

    map_text: str = field(default_factory=lambda: flagworld().text)
    slip: float = _default("slip")
    gamma: float = _default("gamma")
    t_max: int = _default("t_max")
    step: int = _default("refit_every")
    seed: int = _default("seed")
    value_tol: float = _default("value_tol")
    epsilon: EpsilonSchedule = EpsilonSchedule()
    em: EMSettings = EMSettings()
    plan: PlanSettings = PlanSettings()

    def __post_init__(self):
        for path in ("slip", "gamma", "t_max", "step", "seed", "value_tol"):
            settings.get(PROTOCOL_PARAMETERS[path]).check(getattr(self, path))
        if self.t_max % self.step:
            raise UserError(f"t_max ({self.t_max}) must be a multiple of step ({self.step})")

    def grid(self) -> GridMap:
        return parse_map(self.map_text)

    def mdp(self) -> FlagWorldMDP:
        return FlagWorldMDP(self.grid(), slip=self.slip, gamma=self.gamma)

    def to_dict(self) -> dict:
        return asdict(self)

    def parameters(self) -> dict:
        """The protocol as ROS parameters (setting name -> value)."""
        values = {}
        for path, name in PROTOCOL_PARAMETERS.items():
            value = self
            for part in path.split("."):
                value = getattr(value, part)
            values[name] = settings.get(name).type(value)
        return values

    @classmethod
    def from_dict(cls, data: dict) -> "ProtocolConfig":
        data = dict(data)
        data["epsilon"] = EpsilonSchedule(**data.get("epsilon", {}))
        data["em"] = EMSettings(**data.get("em", {}))
        data["plan"] = PlanSettings(**data.get("plan", {}))
        return cls(**data)

    def with_settings(self, values: dict) -> "ProtocolConfig":
        """This protocol with some settings changed, by setting name (e.g. ``{"epsilon_end":
        0.0, "observer_policy": "plan"}``); a UserError names an unknown one."""
        by_setting = {name: path for path, name in PROTOCOL_PARAMETERS.items()}
        data = self.to_dict()
        for name, value in values.items():
            if name not in by_setting:
                raise UserError(f"not a protocol setting: {name}")
            *parent, leaf = by_setting[name].split(".")
            (data[parent[0]] if parent else data)[leaf] = value
        return ProtocolConfig.from_dict(data)


#: What every run sets beyond its settings: its learner evaluates against the truth the run
#: knows (``imitation-ros launch`` and the launch file alike).
RUN_FIXED = {"evaluate": True}


@dataclass(frozen=True)
class RunConfig:
    """A ROS run: the protocol, and the settings of the nodes that run it."""

    protocol: ProtocolConfig
    model: str = settings.default("model")
    mode: str = settings.default("mode")
    run: int = settings.default("run")
    rate: float = settings.default("rate")
    #: where the nodes read the map ("" = the shipped FlagWorld); protocol.map_text is its text
    map_file: str = settings.default("map_file")
    #: how the learner sees the mentor (settings.OBSERVATION_SETTINGS; exact: no sensor)
    observation_model: str = settings.default("observation_model")
    observation_noise: float = settings.default("observation_noise")
    observation_dropout: float = settings.default("observation_dropout")
    observation_period: float = settings.default("observation_period")
    #: the learner's window on the sensor's frames (0: every refit smooths them all)
    observation_window: int = settings.default("observation_window")

    def __post_init__(self):
        for name in ("model", "mode", "run", "rate", *settings.OBSERVATION_SETTINGS):
            settings.get(name).check(getattr(self, name))

    def sensor(self) -> Sensor | None:
        """The sensor the learner sees the mentor through (None: exact states); a UserError for
        a noise the model does not take, or a window without a sensor."""
        if self.observation_model == "exact":
            if self.observation_noise or self.observation_dropout or self.observation_window:
                raise UserError("the exact observation model has no noise, dropout or window: "
                                "choose cell, location or pose")
            return None
        try:
            return make_sensor(self.protocol.grid(), self.observation_model,
                               self.observation_noise, self.observation_dropout)
        except ValueError as exc:
            raise UserError(str(exc)) from None

    def parameters(self) -> dict:
        """The ROS parameters of every node of the run (one ``/**`` block serves them all)."""
        return {**self.protocol.parameters(), "mode": self.mode, "run": self.run,
                "rate": float(self.rate), "map_file": self.map_file, "model": self.model,
                **{name: getattr(self, name) for name in settings.OBSERVATION_SETTINGS},
                **RUN_FIXED}

    def to_json(self) -> str:
        return json.dumps({"protocol": self.protocol.to_dict(), "model": self.model,
                           "mode": self.mode, "run": self.run, "rate": self.rate,
                           "map_file": self.map_file,
                           **{name: getattr(self, name)
                              for name in settings.OBSERVATION_SETTINGS}}, indent=1)

    @classmethod
    def from_json(cls, text: str) -> "RunConfig":
        """The run config of :meth:`to_json`'s text. Anything else is a UserError: text longer
        or nested deeper than a run config can be (refused before it is parsed: it comes from
        a bag, anyone's), an unknown field, a value of the wrong JSON type or out of range."""
        def refused(reason) -> UserError:
            return UserError(f"not an imitation_ros run config: {reason}")

        if not isinstance(text, str):
            raise refused(f"a {type(text).__name__}, not text")
        if len(text) > MAX_RUN_JSON:
            raise refused(f"{len(text)} characters, more than {MAX_RUN_JSON}")
        if _nested_deeper(text, MAX_RUN_JSON_DEPTH):
            raise refused(f"nested more than {MAX_RUN_JSON_DEPTH} levels deep")
        try:
            data = _typed(json.loads(text), _run_json_types(), "")
            protocol = ProtocolConfig.from_dict(data.pop("protocol"))
            return cls(protocol=protocol, **data)
        except (ValueError, KeyError, TypeError, AttributeError, OverflowError,
                RecursionError) as exc:
            raise refused(exc) from None


# -- RunConfig.from_json's checks -----------------------------------------------------------------
#: A run config's JSON is a few kilobytes (most of it the map, which has at most
#: gridmap.MAX_STATES cells) and three levels deep.
MAX_RUN_JSON = 8 * 2 ** 20
MAX_RUN_JSON_DEPTH = 8
#: A JSON string, or an unclosed one up to the end (possessive: each character is looked at once).
_JSON_STRING = re.compile(r'"[^"\\]*+(?:\\.[^"\\]*+)*+"?')


def _nested_deeper(text: str, depth: int) -> bool:
    """Whether the JSON ``text`` nests arrays and objects more than ``depth`` deep, found
    without parsing it (the parser recurses once per level): with the strings emptied, the
    running count of opening less closing brackets."""
    codes = np.frombuffer(_JSON_STRING.sub('""', text).encode(), np.uint8)
    steps = np.isin(codes, list(b"[{")).astype(np.int32) - np.isin(codes, list(b"]}"))
    return bool(codes.size) and int(np.cumsum(steps).max()) > depth


def _run_json_types() -> dict:
    """The JSON type of every field of :meth:`RunConfig.to_json` (objects as dicts)."""
    protocol: dict = {"map_text": str, "epsilon": {}, "em": {}, "plan": {}}
    for path, name in PROTOCOL_PARAMETERS.items():
        *parent, leaf = path.split(".")
        (protocol[parent[0]] if parent else protocol)[leaf] = settings.get(name).type
    return {"protocol": protocol, **{name: settings.get(name).type
                                     for name in ("model", "mode", "run", "rate", "map_file",
                                                  *settings.OBSERVATION_SETTINGS)}}


def _typed(data, types: dict, where: str) -> dict:
    """``data`` (parsed JSON) if it is an object with only the fields of ``types``, each of its
    type (an int where a float is expected becomes the float); else TypeError."""
    if not isinstance(data, dict):
        raise TypeError(f"{where.rstrip('.') or 'it'} is a {type(data).__name__}, not an object")
    out = {}
    for key, value in data.items():
        expected = types.get(key)
        if expected is None:
            raise TypeError(f"unknown field {where}{key[:80]}")
        if isinstance(expected, dict):
            out[key] = _typed(value, expected, f"{where}{key}.")
        elif expected is float and type(value) is int:
            out[key] = float(value)
        elif type(value) is not expected:
            raise TypeError(f"{where}{key} must be a {expected.__name__}, got "
                            f"{type(value).__name__}")
        else:
            out[key] = value
    return out
