"""Threads beside the caller's for torch work that must keep one thread's numbers.

Training runs torch on one thread; where two pieces of its work are independent (GST's scene groups, the
cost critic's epoch beside the policy's) they run at once on these threads, each on one torch thread, so
every call does the same single-threaded work it would do in turn: the same numbers, in less time where a
core is free. Callers hand work here only while torch runs on one thread themselves.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

_POOL: dict = {}


def one_thread_pool(threads: int) -> ThreadPoolExecutor:
    """This process's pool of at least ``threads`` threads, each running torch on one thread. Made once
    per process (a forked child, a Ray worker, makes its own: it inherits the pool but not its threads),
    and again, larger, when more threads are asked for."""
    pool = _POOL.get("pool")
    if pool is None or _POOL["pid"] != os.getpid() or _POOL["threads"] < threads:
        if pool is not None and _POOL["pid"] == os.getpid():
            pool.shutdown(wait=False)
        pool = ThreadPoolExecutor(threads, thread_name_prefix="one-torch-thread", initializer=_one_torch_thread)
        _POOL.update(pool=pool, pid=os.getpid(), threads=threads)
    return pool


def _one_torch_thread() -> None:
    import torch

    torch.set_num_threads(1)
