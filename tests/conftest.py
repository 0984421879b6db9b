import time

import numpy as np
import pytest


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture
def wait_for_lines():
    """``wait(path, count, timeout, poll)``: block until the file a subprocess writes holds ``count`` lines,
    or ``timeout`` seconds pass (the test's own assertions then say what was found)."""

    def wait(path, count: int, timeout: float, poll: float) -> None:
        deadline = time.time() + timeout
        while time.time() < deadline and (not path.exists() or path.read_text().count("\n") < count):
            time.sleep(poll)

    return wait
