"""Options and counters of the controller node (`service.node.ControllerNode`).

`NodeOptions` holds the node's run-time options (rates, timeouts, admission limits, robot defaults; times in
seconds, lengths in metres), validated on construction; `NodeStats` the plain counters a node keeps (the same
figures go to Prometheus through `service.node_metrics`), read by tests and benchmarks.
"""

from __future__ import annotations

import collections
import math
import re
from dataclasses import dataclass, field
from typing import Any

from planning.errors import InvalidRequest

_ID_RE = re.compile(r"[A-Za-z0-9_-]{1,64}")

__all__ = ["KINDS", "MAX_SUBTICKS", "NodeOptions", "NodeStats"]

#: The kinds of inbound messages the node subscribes to (its counters are keyed by them).
KINDS = ("pose", "poses", "tracks", "goal", "peers")
#: The most sub-period ticks per control period (`NodeOptions.subticks`): each pays the tick's fixed cost.
MAX_SUBTICKS = 8



@dataclass(frozen=True)
class NodeOptions:
    """Run-time options of a `ControllerNode` (all times in seconds).

    Attributes
    ----------
    rate_hz : float
        Tick rate [Hz].
    pose_timeout_s : float
        A pose older than this (node's receive clock) makes its robot ``stale``.
    track_ttl_s : float
        A track source not heard for this long is dropped.
    status_period_s : float
        Each robot's status is re-published at least this often (and on change).
    forget_after_s : float
        A robot that sent no pose for this long, whatever its state, is forgotten
        (publisher and token undeclared).
    no_pose_timeout_s : float
        A robot with a goal but no pose this long after the goal is forgotten.
    max_robots : int
        Robots served at once (those that have a goal and sent a pose); also the
        most robots held waiting for their first pose.
    goal_budget : int
        Goals a tick takes at most (the rest wait, newest per robot; at most
        ``10 * goal_budget`` goals of unknown robots wait, more are dropped).
    watchdog_s : float
        No tick for this long (at least 3 periods) withdraws the liveliness token.
    robot_radius : float
        Default robot radius [m] when a goal does not give one.
    max_speed : float
        Default speed limit [m/s].
    kinematics : str
        Default kinematics, "holonomic" or "diff-drive".
    mode : str or None
        Controller mode of ``planning.controller`` (None: its default).
    controller : str or None
        Local controller by name (``planning.control.make_controller``, docs/plugins.md; None: improved-apf).
    safety : bool
        The controller's safety layer (``ControllerParams.safety``, `planning.safety`). Default True.
    coordination : bool
        Fleet traffic coordination (`planning.traffic`, `service.coordination`) in every mode but apf.
        Default True.
    ros2 : bool
        Also speak ROS 2 messages (zenoh-bridge-ros2dds keys, `service.node_ros2`). Default False.
    node_id : str or None
        Worker id, in the liveliness key and in every command (None: a random 12-hex id).
    workers_group : str
        Workers group (``""``: the default group). Workers of one group share its robots by rendezvous
        hashing (``service.sharding``); groups stay apart (the group is in the token key).
    predict_poses : bool
        Latency compensation: each pose advanced at its reported velocity to when the tick's command acts
        (`planning.control.latency`; docs/safety.md, "Live latency"). Off by default: measured live it
        removed no contact the uncompensated node had and left 4 of 100 robots unarrived (twice).
    command_delay_s : float
        Expected time from a command's publication until it acts on the robot [s] (hop, the robot's wait for
        its next control cycle), added to the pose's age and the node's tick time in that prediction.
    lease_s : float
        Zenoh lease announced by the node's session (``transport/link/tx/lease``, default 1 s): a hung
        worker's token vanishes after it, and its robots are taken over. Overrides a config file's.
    subticks : int
        Sub-period ticks per control period (1-8, default 1): the tick loop runs at ``subticks x rate_hz``
        and each sub-tick steps only the robots whose pose is new since their last command, at most at the
        control rate each (`service.node_tick`), so a pose waits at most a sub-period instead of a period.
        1 is the once-a-period tick, every fresh robot stepped every tick.
    """

    rate_hz: float = 20.0
    pose_timeout_s: float = 0.5
    track_ttl_s: float = 1.0
    status_period_s: float = 1.0
    forget_after_s: float = 60.0
    no_pose_timeout_s: float = 10.0
    max_robots: int = 1000
    goal_budget: int = 200
    watchdog_s: float = 1.0
    robot_radius: float = 0.2
    max_speed: float = 0.5
    kinematics: str = "holonomic"
    mode: str | None = None
    controller: str | None = None
    node_id: str | None = None
    safety: bool = True
    coordination: bool = True
    ros2: bool = False
    workers_group: str = ""
    lease_s: float = 1.0
    predict_poses: bool = False
    command_delay_s: float = 0.025
    subticks: int = 1

    @classmethod
    def from_settings(cls, settings: Any) -> NodeOptions:
        """Options from a `service.settings.Settings` (fields it lacks keep their defaults)."""
        kw = {}
        for name in cls.__dataclass_fields__:
            for attr in (name, "controller_" + name):
                v = getattr(settings, attr, None)
                if v is not None and not isinstance(v, bool):
                    kw[name] = v
                    break
        for name in ("safety", "ros2", "coordination", "predict_poses"):
            if isinstance(getattr(settings, name, None), bool):
                kw[name] = getattr(settings, name)
        return cls(**kw)

    def __post_init__(self) -> None:
        for name in ("rate_hz", "pose_timeout_s", "track_ttl_s", "status_period_s", "forget_after_s",
                     "no_pose_timeout_s", "watchdog_s", "lease_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InvalidRequest(f"{name} must be a finite number > 0, got {v!r}")
        if not (isinstance(self.command_delay_s, (int, float)) and math.isfinite(self.command_delay_s)
                and 0.0 <= self.command_delay_s <= 1.0):
            raise InvalidRequest(f"command_delay_s must be a number in [0, 1] s, "
                                 f"got {self.command_delay_s!r}")
        if self.controller is not None:
            from planning.control import controller_names

            if self.controller not in (known := controller_names()):
                raise InvalidRequest(f"unknown controller {self.controller!r} (known: {', '.join(known)})")
        for name in ("max_robots", "goal_budget"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                raise InvalidRequest(f"{name} must be an integer >= 1, got {v!r}")
        k = self.subticks
        if not (isinstance(k, int) and not isinstance(k, bool) and 1 <= k <= MAX_SUBTICKS):
            raise InvalidRequest(f"subticks must be an integer in 1..{MAX_SUBTICKS}, got {k!r}")
        g = self.workers_group
        if not isinstance(g, str) or (g and not _ID_RE.fullmatch(g)):
            raise InvalidRequest(f"workers_group must be 1-64 characters of [A-Za-z0-9_-] (or empty), "
                                 f"got {g!r}")


@dataclass
class NodeStats:
    """Plain counters of a node (the same figures go to Prometheus); read them in tests."""

    ticks: int = 0
    missed: int = 0
    overruns: int = 0
    tick_errors: int = 0
    received: dict[str, int] = field(default_factory=lambda: dict.fromkeys(KINDS, 0))
    dropped: dict[tuple[str, str], int] = field(default_factory=dict)
    commands: int = 0
    plans: dict[str, int] = field(default_factory=dict)
    #: robots forgotten, by reason: no_pose, silent, evicted (waited for a pose behind too many newer goals)
    forgotten: dict[str, int] = field(default_factory=dict)
    #: robots this worker took over (``gained``) or handed to another worker (``lost``) on membership changes
    handovers: dict[str, int] = field(default_factory=lambda: {"gained": 0, "lost": 0})
    #: times the worker stopped commanding after its tick loop stalled for about a lease (SIGSTOP, swap)
    suspensions: int = 0
    #: commands withheld after a resume while another worker still listed the robot (`_hold_handback`)
    handback_held: int = 0
    last_tick_s: float = 0.0
    max_tick_s: float = 0.0
    #: latency compensation (`TickMixin._predict`): poses predicted, sum and largest horizon [s]
    predictions: int = 0
    prediction_sum_s: float = 0.0
    prediction_max_s: float = 0.0
    #: Recent ticks as (start [monotonic s], duration [s], lateness [s], ticks skipped before it,
    #: finished after its period ended) - for benchmarks and tests.
    tick_log: collections.deque[tuple[float, float, float, int, bool]] = field(
        default_factory=lambda: collections.deque(maxlen=100_000))

    def dropped_total(self, kind: str | None = None) -> int:
        return sum(n for (k, _), n in self.dropped.items() if kind is None or k == kind)

