"""Suite-wide ordering: fast unit tests first, cross-process tests (tests/integration) last.

Tests that start servers or Zenoh processes are slow and need the kernels
compiled; running them after the unit tests gives quick feedback first and a
warm numba cache later.
"""

from __future__ import annotations

from pathlib import Path

import pytest

_INTEGRATION = Path(__file__).parent / "integration"


def _is_integration(item: pytest.Item) -> bool:
    return _INTEGRATION in Path(str(item.fspath)).parents


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    items.sort(key=_is_integration)  # stable: keeps the order within each group
