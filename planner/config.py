"""Planner settings from a TOML file: every field of the nested frozen settings dataclasses
(``PlannerConfig`` and the weights, solver, vehicle and shield settings inside it) by name.

``load_config(path)`` reads a file with the standard library's ``tomllib`` and applies it over the
defaults with ``dataclasses.replace``; an unknown key, a wrong type or an invalid value is a
``ConfigError`` naming the dotted key (``weights.speed``). ``defaults_toml()`` writes the
defaults, with each field's unit and doc from its source comment, as a file ``load_config`` reads
back. Pure: no printing, no environment.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import re
import tomllib
import types
import typing
from pathlib import Path
from typing import Any

from .core import PlannerConfig


class ConfigError(ValueError):
    """A settings file or value that cannot be used; the message names the key."""


def load_config(path: str | Path, base: PlannerConfig | None = None) -> PlannerConfig:
    """The settings of the TOML file at ``path`` over ``base`` (default: the defaults)."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    try:
        return apply_settings(base if base is not None else PlannerConfig(), data)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def apply_settings(obj, data: dict[str, Any], prefix: str = ""):
    """``obj`` (a frozen dataclass instance) with the values of the nested mapping ``data``."""
    if not isinstance(data, dict):
        raise ConfigError(f"{prefix.rstrip('.') or 'settings'}: expected a table")
    fields = {f.name: f for f in dataclasses.fields(obj)}
    hints = typing.get_type_hints(type(obj))
    changes = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if key not in fields:
            known = ", ".join(sorted(fields))
            raise ConfigError(f"unknown setting {name!r} (known here: {known})")
        current = getattr(obj, key)
        if dataclasses.is_dataclass(current):
            changes[key] = apply_settings(current, value, f"{name}.")
        else:
            changes[key] = _coerce(name, value, hints[key])
    try:
        return dataclasses.replace(obj, **changes)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{prefix.rstrip('.') or 'settings'}: {exc}") from None


def _coerce(name: str, value, hint):
    """``value`` as the type ``hint`` allows (int, float, bool, str, their ``| None`` forms,
    and tuples of those), or a ConfigError naming ``name``."""
    options = typing.get_args(hint) if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union \
        else (hint,)
    for t in options:
        if t is type(None):
            continue
        if t is bool and isinstance(value, bool):
            return value
        if t is int and isinstance(value, int) and not isinstance(value, bool):
            return value
        if t is float and isinstance(value, (int, float)) and not isinstance(value, bool):
            if not math.isfinite(value):
                raise ConfigError(f"{name}: must be finite, got {value}")
            return float(value)
        if t is str and isinstance(value, str):
            return value
        if typing.get_origin(t) is tuple and isinstance(value, list):
            return tuple(value)
    allowed = " or ".join(getattr(t, "__name__", str(t)) for t in options if t is not type(None))
    raise ConfigError(f"{name}: expected {allowed}, got {type(value).__name__} {value!r}")


def defaults_toml(config: PlannerConfig | None = None) -> str:
    """The settings ``config`` (default: the defaults) as TOML, one documented line per field."""
    config = config if config is not None else PlannerConfig()
    lines = ["# riskgame planner settings (riskgame serve --config FILE); units in brackets.",
             "# Every key is optional: a missing key keeps its default; an unknown key is an error."]
    _emit(config, "", lines)
    return "\n".join(lines) + "\n"


def _emit(obj, section: str, lines: list[str]) -> None:
    docs = _field_comments(type(obj))
    nested = []
    if section:
        lines += ["", f"[{section}]"]
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            nested.append((f.name, value))
            continue
        doc = docs.get(f.name, "")
        comment = f"  # {doc}" if doc else ""
        if value is None:
            lines.append(f"# {f.name} = (unset){comment}")
        else:
            lines.append(f"{f.name} = {_toml_value(value)}{comment}")
    for name, value in nested:
        _emit(value, f"{section}.{name}" if section else name, lines)


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise ConfigError(f"cannot write {type(value).__name__} {value!r} as TOML")


_FIELD_LINE = re.compile(r"^\s+(\w+)\s*:[^=#]*(?:=[^#]*)?#\s*(.*)$")


def _field_comments(cls) -> dict[str, str]:
    """The trailing comment of each field line in the dataclass's source (its unit and doc)."""
    try:
        source = inspect.getsource(cls)
    except (OSError, TypeError):
        return {}
    out = {}
    for line in source.splitlines():
        m = _FIELD_LINE.match(line)
        if m:
            out.setdefault(m.group(1), m.group(2).strip())
    return out
