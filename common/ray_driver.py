"""Starting Ray in a driver that handles its own stop signals (``evaluate`` and ``train --sweep``)."""

from __future__ import annotations

import signal


def init_ray_keeping_signals(**kwargs) -> None:
    """``ray.init(**kwargs)`` (quiet), then the SIGINT and SIGTERM handlers that were there before it.

    ray.init puts its own SIGTERM handler in the driver, which kills it on the spot; the caller's handlers
    (finish what is safe to finish, record it, exit 130) must survive it."""
    import ray

    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    ray.init(log_to_driver=False, configure_logging=False, **kwargs)
    for sig, handler in handlers.items():
        if handler is not None:
            signal.signal(sig, handler)
