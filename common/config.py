"""Typed configuration: frozen dataclasses overridden from nested dictionaries, with errors that name
the dotted key. Every package's config uses it: scenario files, ``--mpc-option``, ``train --set``.
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
from typing import Any

import yaml


class ConfigError(ValueError):
    """A configuration value or key is invalid; the message names it."""


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader, also reading YAML 1.2's exponent floats: PyYAML follows YAML 1.1, whose floats need a
    dot, so ``3e-5`` (a learning rate as everyone writes it) would load as the string ``"3e-5"``."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


def load_yaml(text: str) -> Any:
    """``text`` as YAML (a config file, a ``--set`` or ``--mpc-option`` value), with ``1e-4`` and ``2E3``
    read as floats. Raises ``yaml.YAMLError`` on bad YAML."""
    return yaml.load(text, Loader=_Loader)  # noqa: S506 (a SafeLoader subclass)


def check_finite(config, prefix: str = "") -> None:
    """Every number of a config dataclass (tuples included) must be finite: an infinite time limit,
    speed or horizon is always a mistake, and NaN would slip past the range checks."""
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        items = value if isinstance(value, tuple) else (value,)
        for item in items:
            if isinstance(item, float) and not math.isfinite(item):
                raise ConfigError(f"{prefix}{f.name} must be finite, got {value!r}")


def apply_overrides(config: Any, overrides: dict[str, Any], prefix: str = "", file_keys: tuple[str, ...] = ()) -> Any:
    """A copy of dataclass ``config`` with nested ``overrides`` applied and type-checked.

    Unknown keys and values of the wrong type raise :class:`ConfigError` naming the dotted key.
    """
    if not isinstance(overrides, dict):
        raise ConfigError(f"{prefix.rstrip('.') or 'config'} must be a mapping, got {overrides!r}")
    hints = typing.get_type_hints(type(config))
    known = {f.name for f in dataclasses.fields(config)}
    changes = {}
    for key, value in overrides.items():
        dotted = f"{prefix}{key}"
        if key not in known:
            extra = f"; file-level keys: {', '.join(file_keys)}" if file_keys and not prefix else ""
            raise ConfigError(f"unknown key {dotted!r} (known: {', '.join(sorted(known))}{extra})")
        changes[key] = _coerce(hints[key], getattr(config, key), value, dotted)
    try:
        return dataclasses.replace(config, **changes)
    except ConfigError as err:
        raise ConfigError(f"{prefix}{err}" if prefix and not str(err).startswith(prefix) else str(err)) from None


def _coerce(hint: Any, current: Any, value: Any, dotted: str) -> Any:
    """Check ``value`` against the field's type ``hint`` and convert lists to tuples, ints to floats and whole
    floats (``1e7``) to ints."""
    is_union = isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union
    options = typing.get_args(hint) if is_union else (hint,)
    if value is None:
        if type(None) in options:
            return None
        raise ConfigError(f"{dotted} may not be null")
    for option in options:
        if option is type(None):
            continue
        if dataclasses.is_dataclass(option):
            if not isinstance(value, dict):
                raise ConfigError(f"{dotted} must be a mapping of {option.__name__} fields, got {value!r}")
            base = current if isinstance(current, option) else option()
            return apply_overrides(base, value, f"{dotted}.")
        if option is bool:
            if isinstance(value, bool):
                return value
            continue
        if option is int:
            if isinstance(value, int) and not isinstance(value, bool):
                return value
            if isinstance(value, float) and value.is_integer() and abs(value) <= 2**53:
                return int(value)  # total_steps=1e7
            continue
        if option is float:
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                return float(value)
            continue
        if option is str:
            if isinstance(value, str):
                return value
            continue
        if typing.get_origin(option) is tuple:
            item_types = typing.get_args(option)
            if len(item_types) == 2 and item_types[1] is Ellipsis and isinstance(value, (list, tuple)):
                item_types = (item_types[0],) * len(value)  # tuple[float, ...]: any length
            if isinstance(value, (list, tuple)) and len(value) == len(item_types):
                return tuple(_coerce(t, None, v, f"{dotted}[{i}]") for i, (t, v) in enumerate(zip(item_types, value)))
            continue
    names = " or ".join(_type_name(o) for o in options if o is not type(None))
    raise ConfigError(f"{dotted} must be {names}, got {value!r}")


def _type_name(option: Any) -> str:
    if typing.get_origin(option) is tuple:
        args = typing.get_args(option)
        return "a list of numbers" if Ellipsis in args else f"a list of {len(args)} numbers"
    return {bool: "true or false", int: "an integer", float: "a number", str: "a string"}.get(
        option, getattr(option, "__name__", str(option))
    )
