"""Bounded polling for tests that wait on another thread or process (Zenoh sessions, servers, browsers).

`tests/` is on ``sys.path`` under pytest (its ``conftest.py`` lives there), so any test imports it as
``from _waits import wait_for``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")


def wait_for(pred: Callable[[], T], timeout: float, step: float = 0.02) -> T:
    """Poll ``pred`` every ``step`` seconds until it returns something truthy or ``timeout`` seconds passed.

    Returns that truthy value, or ``pred()``'s value after the timeout (falsy unless it just became
    true), so ``assert wait_for(...)`` fails with the condition still unmet and a value-returning ``pred``
    hands its result back.
    """
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(step)
    return pred()
