"""The public surface of `planning`: a literal, sorted ``__all__`` that lists every public name."""

from __future__ import annotations

import importlib
import inspect
import types

import planning
from planning import errors


def test_all_lists_exactly_the_public_names():
    public = sorted(name for name, value in vars(planning).items()
                    if not name.startswith("_") and not isinstance(value, types.ModuleType))
    assert planning.__all__ == public


def test_every_exported_name_is_the_object_its_module_defines():
    """Re-exports, not copies or wrappers: each name is the very object of the module that defines it."""
    for name in planning.__all__:
        value = getattr(planning, name)
        home = importlib.import_module(value.__module__)
        assert home.__name__.startswith("planning."), (name, home.__name__)
        assert getattr(home, name) is value, name


def test_exported_functions_and_classes_are_documented():
    for name in planning.__all__:
        value = getattr(planning, name)
        if inspect.isfunction(value):
            doc = inspect.getdoc(value) or ""
            assert "Parameters" in doc or "Examples" in doc or len(doc.splitlines()) >= 2, name
        elif not issubclass(value, errors.LodestarError):
            assert (inspect.getdoc(value) or "").strip(), name


def test_exported_errors_carry_distinct_design_codes():
    """docs/architecture.md section 4: every concrete error class has its own upper-case code."""
    values = [getattr(planning, n) for n in planning.__all__]
    concrete = [v for v in values
                if isinstance(v, type) and issubclass(v, errors.LodestarError) and "code" in vars(v)]
    codes = [c.code for c in concrete]
    assert len(concrete) == 12 and len(set(codes)) == len(codes), codes
    assert all(c.isupper() and c.replace("_", "").isalpha() for c in codes), codes
