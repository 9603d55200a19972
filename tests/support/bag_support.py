"""Helpers for tests of bags."""

from imitation_ros import settings


def settings_flags(**values) -> list[str]:
    """The `imitation-ros learn` flags giving every setting the learner's estimates depend on,
    the table's defaults or ``values``: what a bag without recorded settings needs."""
    flags = []
    for name in settings.ESTIMATE_SETTINGS:
        flags += [settings.get(name).cli_flag, str(values.get(name, settings.default(name)))]
    return flags


#: settings_flags() of the defaults.
DEFAULT_FLAGS = settings_flags()
