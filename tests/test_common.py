"""Crash-safe files, extras checks and stop requests."""

from __future__ import annotations

import os
import stat

import pytest

from common import MissingExtraError, atomic_output, require, write_atomic


def test_atomic_output_honours_the_umask_and_leaves_no_temporary(tmp_path):
    old = os.umask(0o022)
    try:
        write_atomic(tmp_path / "a.json", "{}\n")
        assert stat.S_IMODE((tmp_path / "a.json").stat().st_mode) == 0o644  # as open() would make it, not 0600
        os.umask(0o077)
        write_atomic(tmp_path / "b.json", "{}\n")
        assert stat.S_IMODE((tmp_path / "b.json").stat().st_mode) == 0o600
    finally:
        os.umask(old)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "b.json"]


def test_a_failed_write_keeps_the_old_file(tmp_path):
    target = tmp_path / "keep.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_output(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("killed")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["keep.txt"]


def test_require_names_the_extra():
    require("rl", "x")  # installed in the dev environment
    import common.extras

    common.extras.EXTRAS["fake"] = ("no_such_module_at_all",)
    try:
        with pytest.raises(MissingExtraError, match=r"needs the \[fake\] extra .*pip install"):
            require("fake", "feature")
    finally:
        del common.extras.EXTRAS["fake"]


def test_stop_requests_notes_a_signal_and_puts_the_old_handlers_back():
    import os
    import signal

    from common.stopping import stop_requests

    seen = []
    before = signal.signal(signal.SIGTERM, lambda signum, frame: seen.append(signum))
    try:
        with stop_requests() as stop_requested:
            assert not stop_requested()
            os.kill(os.getpid(), signal.SIGTERM)  # handled at once, in this (the main) thread
            assert stop_requested() and seen == []
        os.kill(os.getpid(), signal.SIGTERM)
        assert seen == [signal.SIGTERM]
    finally:
        signal.signal(signal.SIGTERM, before)
