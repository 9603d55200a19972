"""The settings table is the one home of every setting: the shipped YAML, the core's dataclasses,
the command-line flags and (in tests/ros/test_settings_declared.py and test_launch_file.py) the
nodes' declared parameters and the launch file agree with it, value by value."""

import argparse
import math

import pytest
import yaml

from imitation_ros import settings
from imitation_ros.cli.main import build_parser
from imitation_ros.config import EMSettings, ProtocolConfig, RunConfig
from imitation_ros.control.exploration import EpsilonSchedule
from imitation_ros.ros import system
from support import REPO


def test_shipped_yaml_is_the_generated_one():
    assert (REPO / "config/imitation.yaml").read_text() == settings.params_yaml()


def test_shipped_yaml_values_equal_the_table():
    """One wildcard block holds every default of every node of a run, each with one meaning,
    but for the settings whose defaults differ between the nodes (each node keeps its own)."""
    config = yaml.safe_load((REPO / "config/imitation.yaml").read_text())
    assert list(config) == ["/**"]
    values = config["/**"]["ros__parameters"]
    split = settings.per_node_defaults()
    assert split == {"min_subscribers": {"em_learner": 0, "mentor_tracker": 1, "mentor_sim": 1,
                                         "observer_agent": 1}}
    for node in settings.SYSTEM_NODES:
        for setting in settings.for_node(node):
            if setting.name not in split:
                assert values[setting.name] == setting.ros_default, (node, setting.name)
    assert set(values) == {s.name for n in settings.SYSTEM_NODES for s in settings.for_node(n)
                           } - set(split)


def test_writable_settings_say_when_and_the_others_why_not():
    """The settings safe to change while running are writable exactly where they apply; every
    descriptor says which it is."""
    writable = {(node, s.name) for s in settings.SETTINGS for node in s.nodes
                if s.writable_on(node)}
    assert writable == {("em_learner", "refit_every"), ("em_learner", "dynamics_every"),
                        ("em_learner", "evaluate"), ("mentor_sim", "rate"),
                        ("observer_agent", "rate"),
                        *((node, f"epsilon_{part}") for node in ("em_learner", "observer_agent")
                          for part in ("start", "end", "half_life"))}
    for s in settings.SETTINGS:
        assert set(s.writable) <= set(s.nodes), s.name
        for node in s.nodes:
            description = s.description(node)
            assert description.startswith(s.help + " [")
            assert ("[writable: " if s.writable_on(node) else "[read-only: ") in description


def test_dataclass_defaults_are_the_table_defaults():
    protocol, em, epsilon, run = ProtocolConfig(), EMSettings(), EpsilonSchedule(), RunConfig(
        ProtocolConfig())
    assert protocol.parameters() == {name: settings.default(name) for name in
                                     ("seed", "refit_every", "t_max", "slip", "gamma",
                                      "value_tol", "epsilon_start", "epsilon_end",
                                      "epsilon_half_life", "em_n_iter", "em_tol", "tau_prior",
                                      "pi_prior", "em_init", "em_warm_start", "observer_policy",
                                      "plan_known", "plan_support")}
    assert (em.n_iter, em.tol, em.init) == (settings.default("em_n_iter"),
                                            settings.default("em_tol"),
                                            settings.default("em_init"))
    assert epsilon.half_life == settings.default("epsilon_half_life")
    assert (run.model, run.mode, run.rate, run.map_file) == (
        settings.default("model"), settings.default("mode"), settings.default("rate"),
        settings.default("map_file"))


def _defaults(argv: list[str]) -> dict:
    """The parsed defaults of one command (only its own flags)."""
    parser = build_parser(argv)
    sub = parser
    for word in argv:
        sub = next(a for a in sub._actions if isinstance(a, argparse._SubParsersAction)
                   ).choices[word]
    return {a.dest: a.default for a in sub._actions if a.option_strings and a.dest != "help"}


def test_launch_flags_default_to_the_table():
    defaults = _defaults(["launch"])
    for name in system.LAUNCH_ARGUMENTS:
        expected = None if name == "map_file" else settings.default(name, "mentor_sim")
        assert defaults[name] == expected, name


def test_experiment_flags_default_to_the_table():
    defaults = _defaults(["experiment", "fig2a"])
    for name in ("t_max", "refit_every", "slip", "seed", "em_n_iter", "em_tol"):
        assert defaults[name] == settings.default(name), name
    for name in ("epsilon_start", "epsilon_end", "epsilon_half_life"):
        assert defaults[name] is None, name     # the tuned value, else the table's (test_tune)
    assert _defaults(["experiment", "fig2b"])["slip"] == settings.default("slip")


@pytest.mark.parametrize("setting", [s for s in settings.SETTINGS if s.low is not None],
                         ids=lambda s: f"{s.nodes[0]}.{s.name}")
def test_numeric_settings_check_their_range(setting):
    assert setting.check(setting.default) == setting.default
    assert setting.check(setting.low) == setting.low
    below = setting.low - (1 if setting.type is int else max(abs(setting.low) * 1e-3, 1e-3))
    with pytest.raises(ValueError, match=setting.name):
        setting.check(below)
    if setting.type is float:
        with pytest.raises(ValueError):
            setting.check(math.nan)


def test_flags_reject_out_of_range_values_in_one_line(capsys):
    with pytest.raises(SystemExit) as exit_:
        build_parser(["launch", "--rate", "0"]).parse_args(["launch", "--rate", "0"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "rate must be in [0.01, 1e+06], got 0.0" in err


def test_every_setting_says_what_it_is_for():
    for setting in settings.SETTINGS:
        assert setting.help and setting.nodes and all(n in settings.NODES for n in setting.nodes)
        assert not (setting.choices and setting.low is not None), setting.name
        if setting.choices:
            assert setting.default in setting.choices, setting.name
