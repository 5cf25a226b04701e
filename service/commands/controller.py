"""`lodestar controller`: run the Zenoh controller node alone.

By default it joins an existing Zenoh network as a client (``--connect``, default
``tcp/127.0.0.1:7447``, where `lodestar serve` listens); with ``--listen`` and no
``--connect`` it runs its own router instead. Maps come from the same SQLite
store as the service (``--data-dir``) and/or a map file given as ``--default-map``.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import threading
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from planning.controller import MODES
from planning.errors import InvalidRequest
from planning.vocabulary import Kinematics

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "controller", help="run the Zenoh controller node alone (poses in, velocity commands out)",
        description="Run the controller node: subscribes lodestar/pose/*, lodestar/poses/*, "
        "lodestar/tracks/* and lodestar/goal/*, publishes lodestar/cmd/{robot}, lodestar/path/{robot} and "
        "lodestar/status/{robot} at a fixed rate. Runs until interrupted (or --duration).")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="Zenoh endpoint of a router to join, repeatable (default tcp/127.0.0.1:7447 "
                   "unless --listen is given)")
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help="run an embedded Zenoh router listening here (used when --connect is not given)")
    p.add_argument("--zenoh-config", default=None, metavar="FILE", help="Zenoh JSON5 config file")
    p.add_argument("--rate", type=float, default=20.0, metavar="HZ", help="tick rate [Hz] (default 20)")
    p.add_argument("--data-dir", type=Path, default=None, metavar="DIR",
                   help="directory of the service's map store (maps.sqlite3); default: the service's")
    p.add_argument("--default-map", default=None, metavar="ID_OR_FILE",
                   help="map for goals without map_id: a stored map id or a map file")
    p.add_argument("--mode", default=None,
                   help=f"controller mode ({', '.join(MODES)}, or a plugin mode; default elliptic)")
    p.add_argument("--controller", default=None, metavar="NAME",
                   help="local controller by name (default improved-apf; plugins: docs/plugins.md)")
    p.add_argument("--coordination", action=argparse.BooleanOptionalAction, default=True,
                   help="fleet traffic coordination: robots take turns in passages too narrow for two "
                   "(default on in every mode but apf; --no-coordination: off; docs/traffic.md)")
    p.add_argument("--safety", action=argparse.BooleanOptionalAction, default=True,
                   help="the safety layer: commands replaced by the closest velocity safe against walls, "
                   "robots and tracks (default on; --no-safety: the modes as published)")
    p.add_argument("--pose-timeout", type=float, default=0.5, metavar="S",
                   help="a pose older than this makes its robot stale [s] (default 0.5)")
    p.add_argument("--track-ttl", type=float, default=1.0, metavar="S",
                   help="tracks not refreshed within this are dropped [s] (default 1.0)")
    p.add_argument("--robot-radius", type=float, default=0.2, metavar="M",
                   help="default robot radius when a goal gives none [m] (default 0.2)")
    p.add_argument("--max-speed", type=float, default=0.5, metavar="M_S",
                   help="default speed limit when a goal gives none [m/s] (default 0.5)")
    p.add_argument("--kinematics", choices=[k.value for k in Kinematics], default=Kinematics.HOLONOMIC.value,
                   help="default kinematics when a goal gives none")
    p.add_argument("--max-robots", type=int, default=1000, metavar="N",
                   help="robots served at once; one more gets a failed status ROBOT_LIMIT (default 1000)")
    p.add_argument("--goal-budget", type=int, default=200, metavar="N",
                   help="goals taken per tick, the rest wait (default 200)")
    p.add_argument("--no-pose-timeout", type=float, default=10.0, metavar="S",
                   help="a robot with a goal but no pose this long is forgotten [s] (default 10)")
    p.add_argument("--forget-after", type=float, default=60.0, metavar="S",
                   help="a robot without a pose this long, in any state, is forgotten [s] (default 60)")
    p.add_argument("--watchdog", type=float, default=1.0, metavar="S",
                   help="no tick for this long (at least 3 periods) withdraws the liveliness token [s] "
                   "(default 1)")
    p.add_argument("--ros2", action="store_true", default=_env_flag("LODESTAR_ROS2"),
                   help="also speak ROS 2 messages over Zenoh in zenoh-bridge-ros2dds's keys: {robot}/odom, "
                   "{robot}/goal_pose in, {robot}/cmd_vel, {robot}/plan out (also LODESTAR_ROS2=true)")
    p.add_argument("--node-id", default=None, help="id in lodestar/alive/controller/{id} (default random)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    p.set_defaults(func=_run)


def _env_flag(name: str) -> bool:
    """A boolean environment variable (true/1/yes/on)."""
    return os.environ.get(name, "").strip().lower() in ("1", "true", "yes", "on")


def _open_store(data_dir: Path | None) -> Any:
    """The service's map store in ``data_dir`` (default: the service's data directory)."""
    from service.settings import Settings
    from service.store import MapStore

    settings = Settings() if data_dir is None else Settings(data_dir=data_dir)
    return MapStore(settings.db_path)


def _run(args: argparse.Namespace) -> int:
    from service.node import ControllerNode, NodeOptions

    if not args.rate > 0:
        raise InvalidRequest(f"--rate must be > 0 Hz, got {args.rate}")
    connect = args.connect
    if connect is None and not args.listen:
        connect = ["tcp/127.0.0.1:7447"]
    settings = SimpleNamespace(zenoh_connect=connect or [], zenoh_listen=args.listen or [],
                               zenoh_config=args.zenoh_config, rate_hz=args.rate,
                               default_map=args.default_map)
    options = NodeOptions(rate_hz=args.rate, pose_timeout_s=args.pose_timeout, track_ttl_s=args.track_ttl,
                          robot_radius=args.robot_radius, max_speed=args.max_speed,
                          kinematics=args.kinematics, mode=args.mode, controller=args.controller,
                          node_id=args.node_id,
                          max_robots=args.max_robots, goal_budget=args.goal_budget,
                          no_pose_timeout_s=args.no_pose_timeout, forget_after_s=args.forget_after,
                          watchdog_s=args.watchdog, safety=args.safety, ros2=args.ros2,
                          coordination=args.coordination)
    store = _open_store(args.data_dir)
    stop = threading.Event()
    old = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    node = ControllerNode(settings, store, options=options)
    try:
        node.start()
        print(f"lodestar controller {node.node_id}: {args.rate:g} Hz, "
              f"{'connected to ' + ','.join(connect) if connect else 'router on ' + ','.join(args.listen)}, "
              f"default map {node.default_map or '-'}", flush=True)
        stop.wait(args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        node.close()
        signal.signal(signal.SIGTERM, old)
        store.close()
    s = node.stats
    print(f"lodestar controller: {s.ticks} ticks, {s.missed} missed deadlines, {s.commands} commands, "
          f"{s.dropped_total()} dropped messages", flush=True)
    return 0
