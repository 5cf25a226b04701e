"""The controller modes: what each switches on (`ModeSpec`) and the name -> spec registry (`register_mode`).

A mode is a set of switches the one control law (`planning.control.pipeline.step`) reads per robot, so a
single step can serve robots in different modes. Lodestar's four modes (`planning.vocabulary.Mode`) are
registered here, in order of sophistication (the paper's Table 3 columns, then the predictive extension);
a package adds one with one `register_mode` call, or through the entry point group ``lodestar.modes``
(``name = "module:SPEC"``, a `ModeSpec`), read at the first lookup of a name that is not registered.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any, overload

import numpy as np

from planning.entry_points import unread_entry_points
from planning.errors import InvalidRequest
from planning.vocabulary import Mode

__all__ = ["MODES", "MODE_ENTRY_POINT_GROUP", "MODE_REGISTRY", "ModeSpec", "mode_code", "mode_flags",
           "register_mode"]

log = logging.getLogger(__name__)

#: Entry point group through which installed packages add controller modes.
MODE_ENTRY_POINT_GROUP = "lodestar.modes"


@dataclass(frozen=True)
class ModeSpec:
    """What a controller mode switches on.

    Attributes
    ----------
    anchors : bool      follow the pruned A* waypoints as successive anchors (else the goal only)
    elliptic : bool     elliptic range of eq. 5-7 and the perpendicular escape of section 5.4
                        (else the fixed rho0 = b of the classic method)
    predictive : bool   time-to-collision evasion with a committed side, and replanning when stuck
    summary : str       one line for listings
    """

    anchors: bool
    elliptic: bool
    predictive: bool
    summary: str = ""


#: The mode registry: name -> what it switches on, in registration order (built-ins first). Add to it
#: with `register_mode`, which keeps `MODES` and the step's switch table in step.
MODE_REGISTRY: dict[str, ModeSpec] = {
    Mode.APF.value: ModeSpec(False, False, False,
                             "classic APF: attraction to the final goal only, fixed rho0"),
    Mode.GUIDED.value: ModeSpec(True, False, False, "A* anchors + classic fixed rho0"),
    Mode.ELLIPTIC.value: ModeSpec(True, True, False,
                                  "A* anchors + elliptic rho0 + perpendicular escape (the paper)"),
    Mode.PREDICTIVE.value: ModeSpec(True, True, True,
                                    "elliptic + time-to-collision evasion + replanning when stuck"),
}
_LOCK = threading.RLock()
_flags: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None


class _ModeNames(Sequence[str]):
    """The registered mode names, read live from `MODE_REGISTRY` (so ``from ... import MODES`` taken before
    a `register_mode` still sees the new mode): a sequence of str, equal to the tuple of its names.

    ``name in MODES`` also reads the ``lodestar.modes`` entry points once, the first time a name is missing.
    """

    def __iter__(self) -> Iterator[str]:
        return iter(tuple(MODE_REGISTRY))

    def __len__(self) -> int:
        return len(MODE_REGISTRY)

    @overload
    def __getitem__(self, i: int) -> str: ...
    @overload
    def __getitem__(self, i: slice) -> tuple[str, ...]: ...
    def __getitem__(self, i: Any) -> Any:
        return tuple(MODE_REGISTRY)[i]

    def __contains__(self, name: object) -> bool:
        if isinstance(name, str) and name not in MODE_REGISTRY:
            _read_entry_points()
        return name in MODE_REGISTRY

    def index(self, name: Any, start: int = 0, stop: int | None = None) -> int:
        return mode_code(name)

    def __eq__(self, other: object) -> bool:
        if isinstance(other, str) or not isinstance(other, Sequence):
            return NotImplemented
        return tuple(self) == tuple(other)

    def __hash__(self) -> int:
        return hash(tuple(self))

    def __repr__(self) -> str:
        return repr(tuple(self))


#: Controller mode names, in registry order (a live view of `MODE_REGISTRY`).
MODES: Sequence[str] = _ModeNames()


def register_mode(name: str, spec: ModeSpec, *, replace: bool = False) -> None:
    """Register controller mode ``name``: every robot in it gets the switches of ``spec``.

    Raises
    ------
    ValueError
        ``name`` is already registered and ``replace`` is false, or ``spec`` is not a `ModeSpec`.

    Examples
    --------
    >>> register_mode("anchored-predictive", ModeSpec(True, False, True, "anchors + evasion, fixed rho0"))
    >>> "anchored-predictive" in MODES, bool(mode_flags()[1][mode_code("anchored-predictive")])
    (True, False)
    >>> _ = MODE_REGISTRY.pop("anchored-predictive"); _reset_flags()
    """
    if not isinstance(spec, ModeSpec):
        raise ValueError(f"mode {name!r}: expected a ModeSpec, got {type(spec).__name__}")
    if not isinstance(name, str) or not name:
        raise ValueError(f"a mode name must be a non-empty string, got {name!r}")
    with _LOCK:
        if name in MODE_REGISTRY and not replace:
            raise ValueError(f"a controller mode named {name!r} is already registered")
        MODE_REGISTRY[name] = spec
        _reset_flags()


def _reset_flags() -> None:
    global _flags
    _flags = None


def _read_entry_points() -> None:
    with _LOCK:
        for ep in unread_entry_points(MODE_ENTRY_POINT_GROUP, "mode", MODE_REGISTRY):
            try:
                register_mode(ep.name, ep.load())
            except Exception as exc:  # a broken plugin must not break Lodestar: named, then skipped
                log.error("mode entry point %s = %s cannot be loaded: %s: %s", ep.name, ep.value,
                          type(exc).__name__, exc)


def mode_code(name: str) -> int:
    """The code of mode ``name`` (its index in `MODES`); `InvalidRequest` naming it and the known ones."""
    if name not in MODES:
        raise InvalidRequest(f"controller mode {name!r} is not one of {', '.join(MODES)}")
    return list(MODE_REGISTRY).index(name)


def mode_flags() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-mode switches as bool arrays indexed by mode code (`mode_code`), rebuilt after a registration.

    Returns
    -------
    anchors, elliptic, predictive : ndarray (len(MODES),) of bool
    """
    global _flags
    f = _flags
    if f is None:
        with _LOCK:
            specs = list(MODE_REGISTRY.values())
            f = (np.array([m.anchors for m in specs], bool), np.array([m.elliptic for m in specs], bool),
                 np.array([m.predictive for m in specs], bool))
            _flags = f
    return f
