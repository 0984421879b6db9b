"""PASS/FAIL against a benchmark's targets; ``--check`` makes a miss the exit status."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field


@dataclass
class Targets:
    """Measured figures beside their targets."""

    rows: list[tuple[str, float, str, float, str]] = field(default_factory=list)

    def at_least(self, name: str, value: float, target: float, unit: str = "") -> None:
        self.rows.append((name, value, ">=", target, unit))

    def at_most(self, name: str, value: float, target: float, unit: str = "") -> None:
        self.rows.append((name, value, "<=", target, unit))

    def report(self, check: bool) -> int:
        """Print one line per target; with ``check``, 1 if any was missed."""
        missed = 0
        for name, value, op, target, unit in self.rows:
            ok = value >= target if op == ">=" else value <= target
            missed += not ok
            print(f"{'PASS' if ok else 'FAIL'}  {name}: {value:,.4g}{unit} (target {op} {target:,.4g}{unit})")
        return int(check and missed > 0)


def add_check_flag(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--check", action="store_true", help="exit with status 1 when a target is missed")
