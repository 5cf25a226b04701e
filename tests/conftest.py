"""Suite-wide ordering: fast unit tests first, cross-process tests (tests/integration) last.

Tests that start servers or Zenoh processes are slow and need the kernels
compiled; running them after the unit tests gives quick feedback first and a
warm numba cache later.

Under pytest-xdist (``make test`` runs ``-n 2 --dist worksteal``) each worker sorts the same way;
worksteal hands each worker half of this order, so the unit tests compile the kernels first and
the integration tests, at the end, run on both workers once one has stolen from the other's tail.
A test marked ``exclusive`` (one that compares a real-time run with the simulated one) runs alone:
it waits for the other worker's current test to end, and the other worker waits for it.
"""

from __future__ import annotations

import fcntl
import os
from collections.abc import Iterator
from pathlib import Path

import pytest

_INTEGRATION = Path(__file__).parent / "integration"


def _is_integration(item: pytest.Item) -> bool:
    return _INTEGRATION in Path(str(item.fspath)).parents


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    items.sort(key=_is_integration)  # stable: keeps the order within each group


@pytest.fixture(autouse=True)
def _exclusive_across_workers(request: pytest.FixtureRequest,
                              tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """Under pytest-xdist, a test marked ``exclusive`` runs while no other worker runs a test.

    A readers-writer lock on files every worker of the run shares (the parent of the workers'
    base temporary directories): each test holds ``exclusive.lock`` shared, an exclusive test
    holds it alone. The turnstile keeps the exclusive test from waiting forever behind a worker
    that takes the shared lock again test after test. Without xdist it does nothing.
    """
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        yield
        return
    root = tmp_path_factory.getbasetemp().parent
    alone = request.node.get_closest_marker("exclusive") is not None
    with open(root / "exclusive.turnstile", "a") as turnstile, open(root / "exclusive.lock", "a") as lock:
        fcntl.flock(turnstile, fcntl.LOCK_EX)
        try:
            fcntl.flock(lock, fcntl.LOCK_EX if alone else fcntl.LOCK_SH)
        finally:
            if not alone:
                fcntl.flock(turnstile, fcntl.LOCK_UN)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
            if alone:
                fcntl.flock(turnstile, fcntl.LOCK_UN)
