"""Small pieces every package of the toolkit uses: typed config overrides and crash-safe files.

It imports nothing of ours, so ``sim``, ``conformal`` and the rest can all depend on it.
"""

from .extras import MissingExtraError, require
from .files import atomic_output, write_atomic

__all__ = ["MissingExtraError", "atomic_output", "require", "write_atomic"]


def version() -> str:
    """The installed package's version (``--version`` of every command)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as installed

    try:
        return f"conformal-crowdnav {installed('conformal-crowdnav')}"
    except PackageNotFoundError:
        return "conformal-crowdnav (not installed)"
