"""Local controllers behind one seam: the `LocalController` protocol and the name -> factory registry.

In the manner of Nav2's ``nav2_core::Controller``: a local controller is anything with the four methods of
`LocalController` (``set_robot``, ``set_path``, ``remove_robot``, ``step``), as Lodestar's own
`planning.control.controller.Controller` has them. Controllers are created by name with `make_controller`,
which the scenario simulator (``controller.plugin`` in scenario files, ``lodestar scenario run
--controller``) and the controller node use:

- ``"improved-apf"`` (`DEFAULT_CONTROLLER`): the paper's improved APF with Lodestar's modes, safety layer
  and replanning (`planning.control.controller.Controller`);
- anything registered with `register_controller`, or installed by a package under the entry point group
  ``lodestar.controllers``: ``name = "module:factory"``. Entry points are read once, at the first lookup of
  a name that is not registered, and a factory is imported only when its name is asked for.

A factory is called as ``factory(params, grid, **options)``: ``params`` the `ControllerParams` of the run
(a plugin reads what it needs, at least ``goal_tolerance``), ``grid`` the static map
(`planning.grid.OccupancyGrid`, or None), ``options`` what the caller passes (the node passes
``max_replans``; accept and ignore what you do not use). docs/plugins.md walks through a plugin.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from importlib import metadata
from typing import Any, Protocol, runtime_checkable

import numpy as np

from planning.control.batch import Tracks
from planning.control.controller import Controller, StepOutput
from planning.control.params import ControllerParams
from planning.entry_points import load, unread_entry_points
from planning.errors import InvalidRequest, LodestarError
from planning.grid import OccupancyGrid
from planning.vocabulary import Kinematics

__all__ = [
    "CONTROLLER_ENTRY_POINT_GROUP",
    "DEFAULT_CONTROLLER",
    "ControllerFactory",
    "LocalController",
    "controller_names",
    "make_controller",
    "register_controller",
]

log = logging.getLogger(__name__)

#: The controller made when none is named: the paper's improved APF.
DEFAULT_CONTROLLER = "improved-apf"
#: Entry point group through which installed packages add local controllers.
CONTROLLER_ENTRY_POINT_GROUP = "lodestar.controllers"


@runtime_checkable
class LocalController(Protocol):
    """A local controller for many robots: paths in, velocity commands out, one `step` per tick.

    World frame; metres, m/s, radians, seconds. Robots are keyed by id. The caller owns the clock: in the
    simulator ``t`` is simulated time, in the node the node's monotonic clock.

    Optional, used when present: ``path(robot_id) -> ndarray (K, 2)`` (the robot's current path, after
    any replanning: the node republishes it for robots in `StepOutput.replan`; the simulator draws it),
    ``clear_path(robot_id)``.
    """

    def set_robot(self, robot_id: str, *, radius: float, max_speed: float,
                  kinematics: str = Kinematics.HOLONOMIC, group: int = 0, mode: str | None = None) -> None:
        """Add or update a robot: disc ``radius`` [m], ``max_speed`` [m/s], kinematics "holonomic" or
        "diff-drive" (`planning.vocabulary.Kinematics`); ``group``: robots of different groups never
        interact; ``mode``: a controller mode for this robot (None: the controller's own)."""
        ...

    def set_path(self, robot_id: str, waypoints: np.ndarray) -> None:
        """Give a known robot its path (K, 2) [m], start..goal; an empty (0, 2) path: planning failed."""
        ...

    def remove_robot(self, robot_id: str) -> None:
        """Forget a robot (no-op if unknown)."""
        ...

    def step(self, t: float, poses: dict[str, np.ndarray], tracks: Tracks, dt: float) -> StepOutput:
        """Commands for the robots in ``poses`` (id -> [x, y, yaw, vx, vy]) among moving obstacles
        ``tracks``; ``dt`` [s] until the next tick. Returns a `StepOutput` in the order of ``poses``
        (`StepOutput.of` builds one from commands alone); unknown ids raise `InvalidRequest`."""
        ...


#: ``factory(params, grid, **options) -> LocalController``.
ControllerFactory = Callable[..., LocalController]


def _improved_apf(params: ControllerParams, grid: OccupancyGrid | None = None, *, cull: bool | None = None,
                  max_replans: int | None = None, **_: Any) -> Controller:
    return Controller(params, grid, cull=cull, max_replans=max_replans)


_METHODS = ("set_robot", "set_path", "remove_robot", "step")
_LOCK = threading.RLock()
_FACTORIES: dict[str, ControllerFactory] = {DEFAULT_CONTROLLER: _improved_apf}


def register_controller(name: str, factory: ControllerFactory, *, replace: bool = False) -> None:
    """Register ``factory`` as the local controller ``name``.

    Raises
    ------
    ValueError
        ``name`` is already registered and ``replace`` is false, or ``factory`` is not callable.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"a controller name must be a non-empty string, got {name!r}")
    if not callable(factory):
        raise ValueError(f"controller {name!r}: the factory must be callable, got {type(factory).__name__}")
    with _LOCK:
        if name in _FACTORIES and not replace:
            raise ValueError(f"a controller named {name!r} is already registered")
        _FACTORIES[name] = factory


def _read_entry_points() -> None:
    for ep in unread_entry_points(CONTROLLER_ENTRY_POINT_GROUP, "controller", _FACTORIES):
        _FACTORIES[ep.name] = _lazy(ep)


def _lazy(ep: metadata.EntryPoint) -> ControllerFactory:
    loaded: list[ControllerFactory] = []

    def factory(*args: Any, **kw: Any) -> LocalController:
        if not loaded:
            loaded.append(load(ep, "controller"))
        return loaded[0](*args, **kw)

    return factory


def controller_names() -> list[str]:
    """Names of every local controller: the built-in one first, then registered and installed ones."""
    with _LOCK:
        _read_entry_points()
        return list(_FACTORIES)


def make_controller(name: str | None, params: ControllerParams, grid: OccupancyGrid | None = None,
                    **options: Any) -> LocalController:
    """A new local controller ``name`` (None: `DEFAULT_CONTROLLER`) for ``params`` on ``grid``.

    Parameters
    ----------
    name : str or None
        A registered or installed controller.
    params : ControllerParams
    grid : OccupancyGrid, optional
        The static map (walls, replanning); None: no walls.
    **options
        Passed to the factory (the built-in one takes ``cull`` and ``max_replans``, see `Controller`).

    Raises
    ------
    InvalidRequest
        No controller of that name (the message names it and every known one), its entry point cannot
        be loaded, or its factory made something without the `LocalController` methods.

    Examples
    --------
    >>> c = make_controller(None, ControllerParams(mode="guided"))
    >>> type(c).__name__, isinstance(c, LocalController)
    ('Controller', True)
    >>> make_controller("dwb", ControllerParams())
    Traceback (most recent call last):
    ...
    planning.errors.InvalidRequest: unknown controller 'dwb' (known: improved-apf)
    """
    key = DEFAULT_CONTROLLER if name is None else name
    with _LOCK:
        factory = _FACTORIES.get(key) if isinstance(key, str) else None
        if factory is None:
            _read_entry_points()
            factory = _FACTORIES.get(key) if isinstance(key, str) else None
        if factory is None:
            raise InvalidRequest(f"unknown controller {str(key)[:80]!r} (known: {', '.join(_FACTORIES)})")
    try:
        made = factory(params, grid, **options)
    except LodestarError:
        raise
    except Exception as exc:  # a plugin's bug: one clear line, naming the plugin
        raise InvalidRequest(f"controller {key!r}: its factory failed: {type(exc).__name__}: {exc}") from exc
    missing = [m for m in _METHODS if not callable(getattr(made, m, None))]
    if missing:
        raise InvalidRequest(f"controller {key!r}: its factory returned {type(made).__name__}, which has no "
                             f"{', '.join(missing)} method")
    return made
