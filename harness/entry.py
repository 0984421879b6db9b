"""Console entry points that check for their package extra before importing anything that needs it."""

from __future__ import annotations

import sys

from common import MissingExtraError, require


def _needs(extra: str, command: str) -> bool:
    try:
        require(extra, command)
    except MissingExtraError as err:
        print(f"{command}: error: {err}", file=sys.stderr)
        return False
    return True


def gst_train() -> int:
    if not _needs("rl", "gst-train"):
        return 2
    from conformal.gst.train import main

    return main()


def gst_eval() -> int:
    if not _needs("rl", "gst-eval"):
        return 2
    from .gst_eval import main

    return main()


def train() -> int:
    if not _needs("rl", "train"):
        return 2
    from rl.cli import main

    return main()
