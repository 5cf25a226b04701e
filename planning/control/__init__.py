"""The APF local controller as a package: one control law, its parameters, modes, state and the stateful
wrapper, each in its own module.

One control law, used by the scenario simulator (sim time) and the Zenoh controller node (real time):
`step` is a pure function over arrays (N robots, M tracks) run as a pipeline of named stages;
`Controller` keeps per-robot paths and state between ticks and calls it. Other local controllers plug in
by name (`make_controller`, entry points ``lodestar.controllers``; docs/plugins.md). Modes are selected per
run by `ControllerParams.mode` (or per robot), and a new one is one `register_mode`:

==========  ==================================================================
apf         classic APF: attraction to the final goal only, fixed rho0 = b
guided      pruned A* waypoints as successive anchors, fixed rho0 = b
elliptic    anchors + elliptic rho0 (eq. 5-7) + perpendicular escape (5.4)
predictive  elliptic + time-to-collision evasion with a committed side, speed
            modulation (yielding) when no lateral escape exists, and stuck
            detection with replanning around the blocked stretch
==========  ==================================================================

Modules
-------
``modes``         `ModeSpec` and the mode registry
``params``        `ControllerParams`
``state``         `ControllerState`, `STATES`, the per-robot column declarations
``batch``         `Tracks`, `RobotBatch`, `StepResult`
``field``         the static map's distance field (`StaticField`, `static_field`)
``spatial_hash``  robot-obstacle pairs in range
``forces``        the pair repulsion and escape kernel (eq. 3-7, section 5.4)
``vectors``       row norms, the speed clamp
``pipeline``      `step` and its stages
``slots``         the capacity-sized per-robot store
``controller``    `Controller`, `StepOutput`
``plugins``       the `LocalController` protocol, the controller registry, `make_controller`

Frames and units: world frame; metres, m/s, radians, seconds. Forces are in "attraction units"
(see `planning.apf`).
"""

from __future__ import annotations

from planning.control.batch import RobotBatch, StepResult, Tracks
from planning.control.controller import Controller, StepOutput
from planning.control.field import StaticField, static_field
from planning.control.modes import MODE_REGISTRY, MODES, ModeSpec, register_mode
from planning.control.params import ControllerParams
from planning.control.pipeline import STAGES, step
from planning.control.plugins import (
    DEFAULT_CONTROLLER,
    LocalController,
    controller_names,
    make_controller,
    register_controller,
)
from planning.control.state import STATES, ControllerState

__all__ = [
    "DEFAULT_CONTROLLER",
    "MODES",
    "MODE_REGISTRY",
    "STAGES",
    "STATES",
    "Controller",
    "ControllerParams",
    "ControllerState",
    "LocalController",
    "ModeSpec",
    "RobotBatch",
    "StaticField",
    "StepOutput",
    "StepResult",
    "Tracks",
    "controller_names",
    "make_controller",
    "register_controller",
    "register_mode",
    "static_field",
    "step",
]
