"""The methods ``evaluate --method`` knows, each a factory of :class:`planners.Planner`."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from planners import ORCAPlanner, Planner, SocialForcePlanner


@dataclass(frozen=True)
class MethodSpec:
    name: str
    description: str
    factory: Callable[[dict], Planner]


METHODS: dict[str, MethodSpec] = {
    spec.name: spec
    for spec in (
        MethodSpec("orca", "ORCA robot planner on the observed humans (CrowdNav baseline)",
                   lambda options: ORCAPlanner()),
        MethodSpec("sf", "social-force robot planner on the observed humans (CrowdNav baseline)",
                   lambda options: SocialForcePlanner()),
        MethodSpec("orca-paper", "ORCA as the authors' baseline runs it: observed humans plus their "
                   "constant-velocity positions 1-5 steps ahead as extra agents",
                   lambda options: ORCAPlanner(future_steps=5, name="orca-paper")),
        MethodSpec("sf-paper", "social force as the authors' baseline runs it: observed humans plus their "
                   "constant-velocity positions 1-5 steps ahead as extra agents",
                   lambda options: SocialForcePlanner(future_steps=5, name="sf-paper")),
    )
}


class UnknownMethodError(ValueError):
    pass


def check_method(name: str) -> None:
    if name not in METHODS:
        raise UnknownMethodError(f"unknown method {name!r}; available: {', '.join(sorted(METHODS))}")


def make_planner(name: str, options: dict | None = None) -> Planner:
    """A fresh planner for method ``name``."""
    check_method(name)
    return METHODS[name].factory(options or {})
