"""Plugins from installed packages: the entry points of a group, read once, loaded by name.

Lodestar's registries (local controllers ``lodestar.controllers``, controller modes ``lodestar.modes``,
global planners ``lodestar.planners``) each read their group here, in the manner of Nav2's pluginlib: a
package declares ``[project.entry-points."lodestar.planners"] name = "module:factory"`` and Lodestar finds
it without being edited. A name already registered wins over an installed one (logged); a plugin that
cannot be imported fails when it is asked for, with an error naming it, never at start-up.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Container
from importlib import metadata
from typing import Any

from planning.errors import InvalidRequest

__all__ = ["load", "unread_entry_points"]

log = logging.getLogger(__name__)

_LOCK = threading.Lock()
_READ: set[str] = set()


def unread_entry_points(group: str, kind: str, taken: Container[str]) -> list[metadata.EntryPoint]:
    """The entry points of ``group`` whose names are not in ``taken``, the first time a group is asked
    for (then always an empty list). ``kind`` names the plugin kind in the log ("planner", ...)."""
    with _LOCK:
        if group in _READ:
            return []
        _READ.add(group)
    fresh = []
    for ep in metadata.entry_points(group=group):
        if ep.name in taken:
            log.warning("%s entry point %s = %s ignored: the name is taken", kind, ep.name, ep.value)
        else:
            fresh.append(ep)
    return fresh


def load(ep: metadata.EntryPoint, kind: str) -> Any:
    """The object ``ep`` names.

    Raises
    ------
    InvalidRequest
        It cannot be imported; the message names the plugin, its target and the error.
    """
    try:
        return ep.load()
    except Exception as exc:
        raise InvalidRequest(f"{kind} {ep.name!r} ({ep.value}) cannot be loaded: "
                             f"{type(exc).__name__}: {exc}") from exc
