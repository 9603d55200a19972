"""Message definitions and type hashes of installed interfaces, in the form rosbag2 stores them.

rosbag2's MCAP storage puts into each schema the type's ``.msg`` text followed by every message
type it depends on, once, depth first (each type's direct dependencies in sorted order), each
introduced by a line of 80 ``=`` and ``MSG: pkg/Type``. The text comes from the installed
``share/<pkg>/msg/<Type>.msg``; the dependency structure and the RIHS01 type hash come from the
type description ``share/<pkg>/msg/<Type>.json`` that rosidl generates next to it (the same
description the type support is built from and DDS announces).
"""

from __future__ import annotations

import functools
import importlib
import json
import os
import re
import sys
from pathlib import Path

from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

SEPARATOR = "=" * 80

_TYPE_NAME = re.compile(r"^([A-Za-z][A-Za-z0-9_]*)/(?:(msg)/)?([A-Za-z][A-Za-z0-9_]*)$")


class DefinitionNotFound(LookupError):
    """A message type whose interface files are not installed."""


def full_type_name(name: str) -> str:
    """``pkg/msg/Type`` for ``pkg/Type`` or ``pkg/msg/Type``."""
    package, _, type_ = _split(name)
    return f"{package}/msg/{type_}"


def short_type_name(name: str) -> str:
    """``pkg/Type``, as the ``MSG:`` lines of a definition name dependencies."""
    package, _, type_ = _split(name)
    return f"{package}/{type_}"


def type_name_of(message_class) -> str:
    """The ``pkg/msg/Type`` name of a generated message class (or instance)."""
    cls = message_class if isinstance(message_class, type) else type(message_class)
    package = cls.__module__.split(".")[0]
    return f"{package}/msg/{cls.__name__}"


def message_class(name: str):
    """The generated Python class of a message type."""
    package, namespace, type_ = _split(name)
    # a name from a bag names a module to import: only an installed interface's, never some
    # other package whose import alone does something
    _interface_file(name, "msg")
    try:
        return getattr(importlib.import_module(f"{package}.{namespace}"), type_)
    except (ImportError, AttributeError) as exc:
        raise DefinitionNotFound(f"message type {name!r} is not installed") from exc


@functools.cache
def message_definition(name: str) -> str:
    """The full ``ros2msg`` definition text of a type, dependencies included."""
    seen: set[str] = set()

    def text_with_dependencies(type_name: str) -> str:
        parts = [_interface_file(type_name, "msg").read_text(encoding="utf-8")]
        for dependency in _direct_dependencies(type_name):
            if dependency not in seen:
                seen.add(dependency)
                parts.append(f"\n{SEPARATOR}\nMSG: {dependency}\n")
                parts.append(text_with_dependencies(dependency))
        return "".join(parts)

    return text_with_dependencies(short_type_name(name))


def type_hash(name: str) -> str:
    """The type's ``RIHS01_...`` hash from its installed type description ("" if it has none)."""
    full = full_type_name(name)
    for entry in _description(name).get("type_hashes", []):
        if entry.get("type_name") == full:
            return entry["hash_string"]
    return ""


def _split(name: str) -> tuple[str, str, str]:
    match = _TYPE_NAME.match(name)
    if not match:
        raise DefinitionNotFound(f"not a message type name: {name!r} (expected pkg/msg/Type)")
    package, namespace, type_ = match.groups()
    return package, namespace or "msg", type_


@functools.cache
def _share_directory(package: str) -> Path:
    # A venv with the ROS wheels is itself an ament prefix; nothing needs to be sourced.
    os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    try:
        return Path(get_package_share_directory(package))
    except (PackageNotFoundError, ValueError) as exc:
        raise DefinitionNotFound(
            f"package {package!r} is not installed (AMENT_PREFIX_PATH="
            f"{os.environ['AMENT_PREFIX_PATH']}): source the ROS underlay that has it, or put "
            f"this venv on AMENT_PREFIX_PATH (export AMENT_PREFIX_PATH=\"$AMENT_PREFIX_PATH:"
            f"{sys.prefix}\")") from exc


def _interface_file(name: str, suffix: str) -> Path:
    package, namespace, type_ = _split(name)
    path = _share_directory(package) / namespace / f"{type_}.{suffix}"
    if not path.is_file():
        raise DefinitionNotFound(f"no {path.name} for {name!r} in {path.parent}")
    return path


@functools.cache
def _description(name: str) -> dict:
    return json.loads(_interface_file(name, "json").read_text(encoding="utf-8"))


@functools.cache
def _direct_dependencies(name: str) -> tuple[str, ...]:
    """The message types a type's fields use, as sorted ``pkg/Type`` names."""
    fields = _description(name)["type_description_msg"]["type_description"]["fields"]
    return tuple(sorted({short_type_name(f["type"]["nested_type_name"])
                         for f in fields if f["type"]["nested_type_name"]}))
