"""Stopping long work cleanly on SIGINT or SIGTERM (``evaluate``, ``train``, ``train --sweep``)."""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Callable, Iterator

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
"""The signals that ask long work to stop at a safe point."""


@contextlib.contextmanager
def stop_requests() -> Iterator[Callable[[], bool]]:
    """While inside, SIGINT and SIGTERM only note the request, so the work can stop at a safe point; yields
    whether one came. The handlers that were there before are put back on leaving."""
    requested: list[int] = []
    previous = {sig: signal.signal(sig, lambda signum, frame: requested.append(signum)) for sig in STOP_SIGNALS}
    try:
        yield lambda: bool(requested)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def init_ray_keeping_signals(**kwargs) -> None:
    """``ray.init(**kwargs)`` (quiet), then the SIGINT and SIGTERM handlers that were there before it.

    ray.init puts its own SIGTERM handler in the driver, which kills it on the spot; the caller's handlers
    (finish what is safe to finish, record it, exit 130) must survive it."""
    import ray

    handlers = {sig: signal.getsignal(sig) for sig in STOP_SIGNALS}
    ray.init(log_to_driver=False, configure_logging=False, **kwargs)
    for sig, handler in handlers.items():
        if handler is not None:
            signal.signal(sig, handler)
