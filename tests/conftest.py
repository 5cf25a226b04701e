"""Suite-wide ordering: fast unit tests first, cross-process tests (tests/integration) last.

Tests that start servers or Zenoh processes are slow and need the kernels
compiled; running them after the unit tests gives quick feedback first and a
warm numba cache later.

Under pytest-xdist (``make test`` runs ``-n 2 --dist worksteal``) each worker sorts the same way;
worksteal hands each worker half of this order, so the unit tests compile the kernels first and
the integration tests, at the end, run on both workers once one has stolen from the other's tail.
"""

from __future__ import annotations

from pathlib import Path

import pytest

_INTEGRATION = Path(__file__).parent / "integration"


def _is_integration(item: pytest.Item) -> bool:
    return _INTEGRATION in Path(str(item.fspath)).parents


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    items.sort(key=_is_integration)  # stable: keeps the order within each group
