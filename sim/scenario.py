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

import copy
import dataclasses
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from common.config import apply_overrides, load_yaml

from .config import ConfigError, WorldConfig

BUILTIN_DIR = Path(__file__).with_name("scenarios")
_FILE_KEYS = ("name", "description", "base")


SETTINGS_ADDED: dict[tuple[str, ...], Any] = {("humans", "groups", "spawn_clearance"): "centre"}
"""Config fields added since runs began recording their scenarios (``run.json``), each with the value every
run had before it existed: :func:`with_settings_added` fills them into such a record, so that a resumed
run is compared on what it ran."""


def with_settings_added(record: dict[str, Any]) -> dict[str, Any]:
    """A copy of a :meth:`Scenario.to_dict` record with each field of :data:`SETTINGS_ADDED` it lacks set
    to its earlier value (only where the field's section exists: ``groups`` is null without groups)."""
    record = copy.deepcopy(record)
    for path, value in SETTINGS_ADDED.items():
        section = record.get("config")
        for key in path[:-1]:
            section = section.get(key) if isinstance(section, dict) else None
        if isinstance(section, dict) and path[-1] not in section:
            section[path[-1]] = value
    return record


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
        data = tomllib.loads(text) if path.suffix.lower() == ".toml" else load_yaml(text)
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
        config = apply_overrides(config, data, file_keys=_FILE_KEYS)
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


__all__ = ["Scenario", "ScenarioError", "apply_overrides", "builtin_scenarios", "get_scenario", "load_scenario_file"]
