"""Episode records (one JSON line each), the run's files, and crash-safe writing."""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from common import write_atomic  # noqa: F401  (re-exported: the harness's writers use it from here)

EPISODES_FILE = "episodes.jsonl"
SUMMARY_JSON = "summary.json"
SUMMARY_CSV = "summary.csv"
SUMMARY_MD = "summary.md"
TIMING_JSON = "timing.json"
RUN_FILE = "run.json"


def episode_key(record: dict) -> tuple:
    """Sort key and identity of an episode record."""
    return (record["method"], record["scenario"], int(record["seed"]), int(record["episode"]))


def episode_line(record: dict) -> str:
    """One record as a line of ``episodes.jsonl`` (strict JSON, keys sorted, newline-terminated)."""
    return json.dumps(json_safe(record), sort_keys=True) + "\n"


def json_safe(value: Any) -> Any:
    """NaN and infinities become null (strict JSON)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


RECORD_KEYS = ("method", "scenario", "seed", "episode", "outcome")
"""Fields every episode record has: its identity (:func:`episode_key`) and how it ended."""


def parse_records(data: bytes, source: Path | str) -> list[dict]:
    """The records of the complete lines of an ``episodes.jsonl``'s contents (what follows the last newline, a
    line a killed run left half-written, is not read); an episode written more than once counts once, as first
    written. ``source`` names the file in errors."""
    records, seen = [], set()
    for number, line in enumerate(data[: data.rfind(b"\n") + 1].splitlines(), start=1):
        if line.strip():
            try:
                record = json.loads(line)
            except json.JSONDecodeError as err:
                raise ValueError(f"{source}: line {number} is not valid JSON ({err.msg})") from None
            if not isinstance(record, dict) or not set(RECORD_KEYS) <= record.keys():
                raise ValueError(f"{source}: line {number} is not an episode record of evaluate")
            key = episode_key(record)
            if key not in seen:  # an episode is counted once, however often it was written
                seen.add(key)
                records.append(record)
    return records


class RunLock:
    """An exclusive lock on a run directory (``.lock``, ``flock``): two ``evaluate`` processes writing one
    run would interleave their episode logs. Released when the process ends, however it ends."""

    def __init__(self, out: Path):
        self.path = out / ".lock"
        self._fd: int | None = None

    def acquire(self) -> bool:
        import fcntl

        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(self._fd)
            self._fd = None
            return False
        return True

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor drops the lock
            self._fd = None


class EpisodeLog:
    """Append-only ``episodes.jsonl``: each finished episode is one line, written in a single call.

    A run killed mid-write leaves at most one partial last line; :meth:`read` drops it (and truncates
    the file back to the last complete line) so a resumed run appends cleanly.
    """

    def __init__(self, path: Path):
        self.path = path
        self._fd: int | None = None

    @staticmethod
    def read(path: Path) -> list[dict]:
        if not path.exists():
            return []
        data = path.read_bytes()
        end = data.rfind(b"\n") + 1
        if end < len(data):
            with open(path, "r+b") as f:
                f.truncate(end)
        return parse_records(data, path)

    def append(self, records: Iterable[dict]) -> None:
        if self._fd is None:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        data = "".join(episode_line(r) for r in records).encode()
        while data:
            written = os.write(self._fd, data)
            data = data[written:]

    def close(self) -> None:
        if self._fd is not None:
            os.fsync(self._fd)
            os.close(self._fd)
            self._fd = None
