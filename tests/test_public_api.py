"""The public surface of `planning`: a literal, sorted ``__all__`` that lists every public name."""

from __future__ import annotations

import types

import planning


def test_all_lists_exactly_the_public_names():
    public = sorted(name for name, value in vars(planning).items()
                    if not name.startswith("_") and not isinstance(value, types.ModuleType))
    assert planning.__all__ == public


def test_every_exported_name_resolves():
    for name in planning.__all__:
        assert getattr(planning, name) is not None
