"""The tuned settings file (written by ``imitation-ros experiment tune``, read by fig2a and fig2b)
and the rule that keeps tuning and reporting apart.

The committed file is :data:`TUNED_FILE`, shipped with the package. It holds, for every method,
the settings the tuning protocol chose, and for the record the search space, every configuration
tried with its score, the budget and the tuning seed. A run's random streams are keyed by the
experiment's seed and the run index (:func:`imitation_ros.seeding.component_rng`), so runs on a
seed other than the tuning seed share no stream with the tuning: :func:`check_reporting_seed` is
the rule, applied by every experiment that reads the file and by the tuner itself.
"""

from __future__ import annotations

import json
from pathlib import Path

from imitation_ros import settings
from imitation_ros.errors import UserError

#: The committed tuning (``imitation-ros experiment tune --out`` this file regenerates it).
TUNED_FILE = Path(__file__).with_name("tuned.json")
#: The seed the committed figures report on (the settings' default seed).
REPORTING_SEED = settings.default("seed")
#: ``--tuned none``: every method with its built-in defaults.
NO_TUNING = "none"
#: The directory that holds the package (the repository's root in a checkout): recorded paths
#: under it are relative to it, so a results.json means the same file on every clone.
PACKAGE_ROOT = Path(__file__).resolve().parents[2]


def load(path: Path | str | None) -> dict | None:
    """The tuned file at ``path`` (None or ``"none"``: no tuning)."""
    if path is None or str(path) == NO_TUNING:
        return None
    path = Path(path)
    try:
        tuned = json.loads(path.read_text())
    except FileNotFoundError:
        raise UserError(f"--tuned {path}: no such file") from None
    except json.JSONDecodeError as exc:
        raise UserError(f"--tuned {path}: not a tuned-settings file ({exc.msg}, line "
                        f"{exc.lineno})") from None
    if not isinstance(tuned, dict) or not isinstance(tuned.get("methods"), dict) or \
            not isinstance(tuned.get("seed"), int):
        raise UserError(f"--tuned {path}: not a tuned-settings file (no seed or methods)")
    return tuned


def chosen_settings(tuned: dict | None) -> dict[str, dict]:
    """method -> the settings the tuning chose for it (empty without a tuning)."""
    if tuned is None:
        return {}
    return {method: dict(entry["chosen"]) for method, entry in tuned["methods"].items()}


def check_reporting_seed(seed: int, tuning_seed: int) -> None:
    """Refuse to report on the seed the settings were tuned on (its runs' streams are the
    tuning's own)."""
    if seed == tuning_seed:
        raise UserError(f"seed {seed} is the tuning seed of these settings: report on another "
                        "seed (or pass --tuned none)")


def recorded_path(path: Path | str) -> str:
    """``path`` as results.json records it: relative to :data:`PACKAGE_ROOT` (POSIX separators)
    when the file lies under it, else as given (an absolute path given stays absolute)."""
    try:
        return Path(path).resolve().relative_to(PACKAGE_ROOT).as_posix()
    except ValueError:
        return str(path)


def for_report(path: Path | str | None, seed: int) -> tuple[dict[str, dict], dict | None]:
    """(method -> chosen settings, what results.json records about the tuning) for an
    experiment reporting on ``seed``; refuses the tuning seed."""
    tuned = load(path)
    if tuned is None:
        return {}, None
    check_reporting_seed(seed, tuned["seed"])
    return chosen_settings(tuned), {"file": recorded_path(path), "seed": tuned["seed"],
                                    "budget": tuned["budget"]}


__all__ = ["NO_TUNING", "REPORTING_SEED", "TUNED_FILE", "check_reporting_seed",
           "chosen_settings", "for_report", "load", "recorded_path"]
