"""Scenarios: named, documented sets of world-config values, loaded from YAML or TOML.

The built-in scenarios (``default``, ``rushing``, ``sf``, ``groups``) are files in ``sim/scenarios/``,
read by the same loader users' files go through. A file looks like::

    name: dense
    description: 30 humans, visible robot
    base: default            # optional: start from a built-in scenario
    humans: {num: 30}
    robot: {visible: true}

Any field of :class:`~sim.config.WorldConfig` may appear, nested as in the dataclasses. ``NAME+visible``
(or the ``visible`` flag of :func:`get_scenario`) makes the robot visible to humans in any scenario;
``visible`` alone is ``default+visible``.
"""

from __future__ import annotations

import dataclasses
import tomllib
import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from .config import ConfigError, WorldConfig

BUILTIN_DIR = Path(__file__).with_name("scenarios")
_FILE_KEYS = ("name", "description", "base")


class ScenarioError(ConfigError):
    """A scenario name, file, key or value is invalid; the message says which."""


@dataclass(frozen=True)
class Scenario:
    """A named world configuration."""

    name: str
    description: str
    config: WorldConfig

    def with_visible_robot(self) -> Scenario:
        """The same scenario with humans reacting to the robot."""
        robot = dataclasses.replace(self.config.robot, visible=True)
        return Scenario(
            f"{self.name}+visible",
            self.description + " The robot is visible to humans.",
            dataclasses.replace(self.config, robot=robot),
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (for run metadata)."""
        return {"name": self.name, "description": self.description, "config": dataclasses.asdict(self.config)}


def builtin_scenarios() -> list[str]:
    """Names of the scenarios shipped with the package."""
    return sorted(p.stem for p in BUILTIN_DIR.glob("*.yaml"))


def get_scenario(spec: str, visible: bool = False) -> Scenario:
    """A built-in scenario by name, or a scenario file by path; ``+visible`` suffix allowed."""
    spec = str(spec)
    if spec.endswith("+visible"):
        spec, visible = spec[: -len("+visible")], True
    if spec == "visible":
        spec, visible = "default", True
    if spec in builtin_scenarios():
        scenario = load_scenario_file(BUILTIN_DIR / f"{spec}.yaml")
    elif Path(spec).suffix.lower() in (".yaml", ".yml", ".toml") or Path(spec).exists():
        scenario = load_scenario_file(spec)
    else:
        raise ScenarioError(
            f"unknown scenario {spec!r}; built-in: {', '.join(builtin_scenarios())} (or give a .yaml/.toml file)"
        )
    return scenario.with_visible_robot() if visible else scenario


def load_scenario_file(path: str | Path) -> Scenario:
    """Read a scenario from a YAML or TOML file, validating every key and value."""
    path = Path(path)
    if not path.is_file():
        raise ScenarioError(f"scenario file {str(path)!r} does not exist")
    try:
        text = path.read_text()
        data = tomllib.loads(text) if path.suffix.lower() == ".toml" else yaml.safe_load(text)
    except (yaml.YAMLError, tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ScenarioError(
            f"scenario file {str(path)!r} is not valid {path.suffix[1:].upper()}: {_parse_error(err)}"
        ) from None
    if data is None or data == {}:
        raise ScenarioError(
            f"scenario file {str(path)!r} is empty; it must hold at least a name or "
            "a config value (e.g. 'base: default')"
        )
    if not isinstance(data, dict):
        raise ScenarioError(f"scenario file {str(path)!r} must hold a mapping, got {type(data).__name__}")
    data = dict(data)
    name = data.pop("name", path.stem)
    description = data.pop("description", "")
    base = data.pop("base", None)
    if not isinstance(name, str) or not name:
        raise ScenarioError(f"scenario file {str(path)!r}: 'name' must be a non-empty string")
    config = WorldConfig()
    if base is not None:
        if base not in builtin_scenarios() or path.resolve() == (BUILTIN_DIR / f"{base}.yaml").resolve():
            raise ScenarioError(
                f"scenario file {str(path)!r}: unknown base scenario {base!r}; "
                f"built-in: {', '.join(builtin_scenarios())}"
            )
        config = get_scenario(base).config
    try:
        config = apply_overrides(config, data)
    except ConfigError as err:
        raise ScenarioError(f"scenario file {str(path)!r}: {err}") from None
    return Scenario(name=name, description=str(description).strip(), config=config)


def _parse_error(err: Exception) -> str:
    """A parser's error in one line, with its line and column."""
    mark = getattr(err, "problem_mark", None)
    if mark is not None:  # YAML: marks count from 0
        problem = getattr(err, "problem", None) or type(err).__name__
        return f"{problem} at line {mark.line + 1}, column {mark.column + 1}"
    text = " ".join(str(err).split())
    return text or type(err).__name__


def apply_overrides(config: Any, overrides: dict[str, Any], prefix: str = "") -> Any:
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
            extra = f"; file-level keys: {', '.join(_FILE_KEYS)}" if not prefix else ""
            raise ConfigError(f"unknown key {dotted!r} (known: {', '.join(sorted(known))}{extra})")
        changes[key] = _coerce(hints[key], getattr(config, key), value, dotted)
    try:
        return dataclasses.replace(config, **changes)
    except ConfigError as err:
        raise ConfigError(f"{prefix}{err}" if prefix and not str(err).startswith(prefix) else str(err)) from None


def _coerce(hint: Any, current: Any, value: Any, dotted: str) -> Any:
    """Check ``value`` against the field's type ``hint`` and convert lists to tuples, ints to floats."""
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
