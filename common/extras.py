"""Optional dependencies (the package's extras), checked before a command starts work."""

from __future__ import annotations

import importlib.util

PACKAGE = "conformal-crowdnav"

EXTRAS: dict[str, tuple[str, ...]] = {
    "mpc": ("osqp", "casadi", "qpsolvers"),
    "rl": ("torch",),
    "robot": ("serial", "rosbags"),
    "ray": ("ray",),
}
"""Modules each extra provides (import names)."""


class MissingExtraError(ImportError):
    """A feature needs an extra that is not installed; the message says what to install."""


def missing_modules(extra: str) -> list[str]:
    """The modules of ``extra`` that cannot be imported here."""
    return [name for name in EXTRAS[extra] if importlib.util.find_spec(name) is None]


def require(extra: str, feature: str) -> None:
    """Raise :class:`MissingExtraError` (one line naming the extra) unless ``extra`` is installed."""
    absent = missing_modules(extra)
    if absent:
        raise MissingExtraError(
            f"{feature} needs the [{extra}] extra (missing: {', '.join(absent)}): pip install '{PACKAGE}[{extra}]'"
        )
