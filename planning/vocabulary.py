"""Lodestar's one vocabulary: the names of robot states, kinematic models and built-in controller modes.

Each is a `enum.StrEnum`, so a member *is* its wire string (``RobotState.WAITING == "waiting"``) and can be
used as a dict key, a JSON value, a Prometheus label and an argparse choice without conversion. Every module
that spells one of these names imports it from here.

Controller modes are a registry that plugins extend (``planning.control``); `Mode` names only the modes
Lodestar ships. Robot states and kinematics are closed sets.
"""

from __future__ import annotations

from enum import StrEnum

__all__ = ["Kinematics", "Mode", "RobotState"]


class RobotState(StrEnum):
    """What a robot is doing, as the controller reports it on ``lodestar/status/{robot}``.

    ``IDLE``        no goal (or the goal was cancelled)
    ``PLANNING``    a goal arrived; the global path is being planned
    ``NAVIGATING``  following the path
    ``WAITING``     holding on purpose for another robot to clear a passage (fleet coordination); the
                    status names the robot it waits for
    ``REACHED``     within the goal tolerance
    ``STUCK``       no progress for the stuck window (the controller keeps trying)
    ``STALE``       the robot's pose is older than the staleness bound: commands are zero
    ``FAILED``      the goal cannot be reached (the status carries the planner's error code)
    """

    IDLE = "idle"
    PLANNING = "planning"
    NAVIGATING = "navigating"
    WAITING = "waiting"
    REACHED = "reached"
    STUCK = "stuck"
    STALE = "stale"
    FAILED = "failed"


class Kinematics(StrEnum):
    """A robot's motion model: ``HOLONOMIC`` takes (vx, vy) in the world frame [m/s]; ``DIFF_DRIVE`` takes
    forward speed v [m/s] and yaw rate w [rad/s, counter-clockwise]."""

    HOLONOMIC = "holonomic"
    DIFF_DRIVE = "diff-drive"


class Mode(StrEnum):
    """The controller modes Lodestar ships, in order of sophistication (the paper's Table 3 columns, then
    Lodestar's predictive extension). Plugins may register more names."""

    APF = "apf"
    GUIDED = "guided"
    ELLIPTIC = "elliptic"
    PREDICTIVE = "predictive"
