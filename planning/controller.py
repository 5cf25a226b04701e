"""The APF local controller's public names, kept at their old import path.

The controller lives in the package `planning.control` (parameters, modes, state, the pipeline of
stages, the stateful wrapper, each in its own module); ``from planning.controller import Controller,
ControllerParams, MODES, STATES, Tracks, ...`` keeps working.
"""

from __future__ import annotations

from planning.control import (
    DEFAULT_CONTROLLER,
    MODE_REGISTRY,
    MODES,
    STATES,
    Controller,
    ControllerParams,
    ControllerState,
    LocalController,
    ModeSpec,
    RobotBatch,
    StaticField,
    StepOutput,
    StepResult,
    Tracks,
    controller_names,
    make_controller,
    register_controller,
    register_mode,
    static_field,
    step,
)
from planning.control.spatial_hash import DENSE_PAIRS as _DENSE_PAIRS
from planning.control.spatial_hash import pairs as _pairs

__all__ = [
    "DEFAULT_CONTROLLER",
    "MODES",
    "MODE_REGISTRY",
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
# `_pairs` is the step's pair finder, used by `planning.safety` through this module.
_ = (_pairs, _DENSE_PAIRS)
