"""Service and controller configuration: one pydantic-settings class, the flags made from it.

Every field can be set from the environment with the ``LODESTAR_`` prefix
(``LODESTAR_DATA_DIR=/srv/lodestar``, ``LODESTAR_MAX_CELLS=4000000``; list
fields take JSON, ``LODESTAR_ZENOH_LISTEN='["tcp/0.0.0.0:7447"]'``). A field
that names a flag and the commands that take it (``cli(...)`` in its
``json_schema_extra``) becomes that flag of ``lodestar serve`` and/or
``lodestar controller`` through `add_arguments`; `overrides` turns the flags
given into keyword arguments, which take precedence over the environment. So
the flag, its variable, its default, its bounds and its help come from one
definition, and both commands honour the same variables
(``LODESTAR_RATE_HZ=50 lodestar controller`` as ``lodestar serve``). The API
token is read from ``LODESTAR_API_TOKEN`` (or the variable named by
``--token-env``) and is never printed or logged.

Examples
--------
>>> import argparse
>>> p = argparse.ArgumentParser()
>>> add_arguments(p, "controller")
>>> overrides(p.parse_args(["--rate", "40", "--no-safety"]), "controller")
{'rate_hz': 40.0, 'safety': False}
"""

from __future__ import annotations

import argparse
import os
import types
import typing
from functools import lru_cache
from pathlib import Path
from typing import Any

import platformdirs
from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from planning.grid import DEFAULT_MAX_CELLS

__all__ = ["Settings", "add_arguments", "cli", "default_data_dir", "from_flags", "get_settings", "overrides"]

#: The commands whose flags come from `Settings`.
COMMANDS = ("serve", "controller")
_BOTH = COMMANDS


def cli(flag: str, commands: tuple[str, ...] = _BOTH, metavar: str | None = None,
        const: Any = None) -> dict[str, Any]:
    """``json_schema_extra`` of a field that is also the flag ``flag`` of ``commands``.

    ``const``: the flag's value may be left out (``--foxglove`` alone means ``const``).
    """
    return {"cli": {"flag": flag, "commands": list(commands), "metavar": metavar, "const": const}}


def default_data_dir() -> Path:
    """The user's data directory for Lodestar (``~/.local/share/lodestar`` on Linux)."""
    return Path(platformdirs.user_data_dir("lodestar", appauthor=False))


class Settings(BaseSettings):
    """Configuration of the HTTP service and of the controller node it hosts.

    Sizes are in bytes or cells, times in milliseconds or hertz as their
    suffixes say.
    """

    model_config = SettingsConfigDict(env_prefix="LODESTAR_", extra="ignore", validate_default=True)

    # -- HTTP ------------------------------------------------------------------
    host: str = Field("127.0.0.1", description="HTTP bind address",
                      json_schema_extra=cli("--host", ("serve",), "ADDR"))
    port: int = Field(8000, ge=0, le=65535, description="HTTP port",
                      json_schema_extra=cli("--port", ("serve",), "PORT"))
    workers: int = Field(1, ge=1, le=64, description="uvicorn worker processes",
                         json_schema_extra=cli("--workers", ("serve",), "N"))
    data_dir: Path = Field(default_factory=default_data_dir, description="directory of the map store "
                           "(maps.sqlite3)", json_schema_extra=cli("--data-dir", metavar="DIR"))
    api_token: SecretStr | None = Field(None, description="when set, requests need Bearer auth")
    max_cells: int = Field(DEFAULT_MAX_CELLS, ge=1, description="largest map accepted [cells]",
                           json_schema_extra=cli("--max-cells", ("serve",), "N"))
    max_body_bytes: int = Field(64 * 1024 * 1024, ge=1024, description="largest request body [bytes]",
                                json_schema_extra=cli("--max-body-bytes", ("serve",), "N"))
    max_path_points: int = Field(100_000, ge=2, description="longest path to prune/validate")
    map_cache_size: int = Field(16, ge=1, description="grids held decoded in memory (LRU)")
    # Counted with each grid's derived arrays (OccupancyGrid.memory_bytes): up to about 100 bytes per cell
    # for a map planned on and prepared (docs/http-hardening.md); the grid in use is always kept.
    map_cache_bytes: int = Field(1 << 30, ge=0, description="bound on the bytes the decoded grids and their "
                                 "derived arrays hold (LRU) [bytes]")
    prepare_maps: bool = Field(True, description="precompute A* landmarks for each map in a background "
                               "thread when it enters the cache (faster plans; same paths)")
    # More threads than cores: a short plan need not wait behind long ones (the numba kernels release
    # the GIL, the OS shares the cores). Bounded, because each running plan holds scratch arrays the
    # size of its map.
    plan_threads: int = Field(default_factory=lambda: min(16, 2 * (os.cpu_count() or 1)), ge=1, le=256,
                              description="threads that run plans off the event loop",
                              json_schema_extra=cli("--plan-threads", ("serve",), "N"))
    max_timeout_ms: float = Field(60_000.0, gt=0, description="cap on timeout_ms [ms]")
    access_log: bool = Field(True, description="one JSON line per request on the 'lodestar.access' logger",
                             json_schema_extra=cli("--access-log", ("serve",)))

    # -- controller node (service/node.py, in the service or alone: lodestar controller) -------------
    controller: bool = Field(False, description="run the Zenoh controller node inside the service "
                             "(lodestar serve runs it unless --no-controller or LODESTAR_CONTROLLER=false)",
                             json_schema_extra=cli("--controller", ("serve",)))
    zenoh_listen: list[str] = Field(default_factory=list, description="Zenoh endpoint the embedded router "
                                    "listens on, repeatable (none: the config file's, else "
                                    "tcp/127.0.0.1:7447)",
                                    json_schema_extra=cli("--listen", metavar="ENDPOINT"))
    zenoh_connect: list[str] = Field(default_factory=list, description="join the Zenoh network at this "
                                     "endpoint (as a client) instead of running a router, repeatable",
                                     json_schema_extra=cli("--connect", metavar="ENDPOINT"))
    zenoh_config: str | None = Field(None, description="Zenoh JSON5 configuration file (e.g. from lodestar "
                                     "secure init); --listen/--connect override its endpoints",
                                     json_schema_extra=cli("--zenoh-config", metavar="FILE"))
    rate_hz: float = Field(20.0, gt=0, le=1000, description="controller rate [Hz]",
                           json_schema_extra=cli("--rate", metavar="HZ"))
    default_map: str | None = Field(None, description="map id or map file the controller uses for goals "
                                    "without map_id", json_schema_extra=cli("--default-map",
                                                                            metavar="ID_OR_FILE"))
    # (controller-node options read by service.node.NodeOptions.from_settings)
    pose_timeout_s: float = Field(0.5, gt=0, description="a pose older than this makes its robot stale [s]",
                                  json_schema_extra=cli("--pose-timeout", metavar="S"))
    track_ttl_s: float = Field(1.0, gt=0, description="tracks not refreshed within this are dropped [s]",
                               json_schema_extra=cli("--track-ttl", metavar="S"))
    robot_radius: float = Field(0.2, gt=0, description="robot radius when a goal gives none [m]",
                                json_schema_extra=cli("--robot-radius", metavar="M"))
    max_speed: float = Field(0.5, gt=0, description="speed limit when a goal gives none [m/s]",
                             json_schema_extra=cli("--max-speed", metavar="M_S"))
    kinematics: str = Field("holonomic", pattern="^(holonomic|diff-drive)$",
                            description="kinematics when a goal gives none: holonomic or diff-drive",
                            json_schema_extra=cli("--kinematics", metavar="KIND"))
    controller_mode: str | None = Field(None, description="controller mode: apf, guided, elliptic, "
                                        "predictive or a plugin mode (default elliptic)",
                                        json_schema_extra=cli("--mode", metavar="MODE"))
    local_controller: str | None = Field(None, description="local controller by name (default improved-apf; "
                                         "plugins: docs/plugins.md)",
                                         json_schema_extra=cli("--controller", ("controller",), "NAME"))
    safety: bool = Field(True, description="the controller's safety layer (planning.safety) in every mode: "
                         "commands replaced by the closest velocity safe against walls, robots and tracks",
                         json_schema_extra=cli("--safety"))
    coordination: bool = Field(True, description="fleet traffic coordination (planning.traffic) in every "
                               "mode but apf: robots take turns in passages too narrow for two "
                               "(docs/traffic.md)",
                               json_schema_extra=cli("--coordination"))
    predict_poses: bool = Field(False, description="latency compensation (experimental): the controller "
                                "advances each robot's pose at its reported velocity to when its command "
                                "acts (pose age + tick time + command delay; docs/safety.md)",
                                json_schema_extra=cli("--predict-poses"))
    command_delay_s: float = Field(0.025, ge=0, le=1, description="expected time from a command's "
                                   "publication until it acts on the robot, in that prediction [s]",
                                   json_schema_extra=cli("--command-delay", metavar="S"))
    ros2: bool = Field(False, description="the controller also speaks ROS 2 messages over Zenoh "
                       "(zenoh-bridge-ros2dds keys {robot}/odom, goal_pose in, cmd_vel, plan out; "
                       "docs/foxglove-and-ros2.md)", json_schema_extra=cli("--ros2"))
    record: str | None = Field(None, description="record the controller's Zenoh topics as MCAP for Foxglove "
                               "until the service stops", json_schema_extra=cli("--record", ("serve",),
                                                                                "FILE.mcap"))
    foxglove: int | None = Field(None, ge=0, le=65535, description="serve the controller's topics live to "
                                 "Foxglove on 127.0.0.1:PORT (the flag alone: 8765)",
                                 json_schema_extra=cli("--foxglove", ("serve",), "PORT", const=8765))
    # (admission control and health of the node: docs/node-admission.md)
    max_robots: int = Field(1000, ge=1, description="robots the controller serves at once; one more is "
                            "refused with a failed status ROBOT_LIMIT",
                            json_schema_extra=cli("--max-robots", metavar="N"))
    goal_budget: int = Field(200, ge=1, description="goals the controller takes per tick (the rest wait)",
                             json_schema_extra=cli("--goal-budget", metavar="N"))
    no_pose_timeout_s: float = Field(10.0, gt=0, description="a robot with a goal but no pose this long "
                                     "is forgotten [s]", json_schema_extra=cli("--no-pose-timeout",
                                                                               metavar="S"))
    forget_after_s: float = Field(60.0, gt=0, description="a robot without a pose this long, in any "
                                  "state, is forgotten [s]", json_schema_extra=cli("--forget-after",
                                                                                   metavar="S"))
    watchdog_s: float = Field(1.0, gt=0, description="no controller tick for this long (at least 3 "
                              "periods) withdraws its liveliness token and makes /healthz answer 503 [s]",
                              json_schema_extra=cli("--watchdog", metavar="S"))

    # (sharded workers: docs/sharding.md; read by NodeOptions.from_settings where the node has them)
    workers_group: str = Field("", pattern="^[A-Za-z0-9_-]{0,64}$", description="workers group: the live "
                               "workers of a group share its robots by rendezvous hashing of robot ids; "
                               "groups stay apart (empty: the one default group)",
                               json_schema_extra=cli("--workers-group", metavar="G"))
    lease_s: float = Field(1.0, gt=0, description="Zenoh lease this worker announces [s]: a hung worker's "
                           "robots are taken over after it", json_schema_extra=cli("--lease", metavar="S"))
    subticks: int = Field(1, ge=1, le=8, description="sub-period ticks per control period: each steps "
                          "only the robots with a new pose, so a pose waits at most 1/(K x rate) for its "
                          "command; every robot still one command per pose at the control rate "
                          "(docs/sharding.md \"Sub-period ticks\")",
                          json_schema_extra=cli("--subticks", metavar="K"))

    # -- metrics of lodestar controller (lodestar serve exports them on /metrics) ----------------------
    metrics_port: int | None = Field(None, ge=0, le=65535, description="serve Prometheus metrics (the "
                                     "node's, process CPU and memory) on this port",
                                     json_schema_extra=cli("--metrics-port", ("controller",), "PORT"))
    metrics_host: str = Field("127.0.0.1", description="bind address of --metrics-port",
                              json_schema_extra=cli("--metrics-host", ("controller",), "ADDR"))

    @field_validator("api_token", mode="before")
    @classmethod
    def _empty_token_is_none(cls, v: Any) -> Any:
        return None if v in ("", None) else v

    @property
    def db_path(self) -> Path:
        """The SQLite file of the map store."""
        return self.data_dir / "maps.sqlite3"

    def summary(self) -> str:
        """One line for the start-up log (the token shows as set/unset only)."""
        fields = {
            "host": self.host, "port": self.port, "workers": self.workers, "data_dir": str(self.data_dir),
            "token": "set" if self.api_token else "unset", "max_cells": self.max_cells,
            "max_body_bytes": self.max_body_bytes, "plan_threads": self.plan_threads,
            "controller": self.controller,
        }
        if self.controller:
            fields.update(zenoh_listen=",".join(self.zenoh_listen) or "-",
                          zenoh_connect=",".join(self.zenoh_connect) or "-",
                          zenoh_config=self.zenoh_config or "-", rate_hz=self.rate_hz,
                          default_map=self.default_map or "-", max_robots=self.max_robots)
        return " ".join(f"{k}={v}" for k, v in fields.items())


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """Settings from the environment (the factory used by ``uvicorn --factory`` workers)."""
    return Settings()


# --------------------------------------------------------------------------- flags from the fields


def _flag_fields(command: str) -> list[tuple[str, Any, dict[str, Any]]]:
    out = []
    for name, f in Settings.model_fields.items():
        spec = (f.json_schema_extra or {}).get("cli") if isinstance(f.json_schema_extra, dict) else None
        if spec and command in spec["commands"]:
            out.append((name, f, spec))
    return out


def _scalar(annotation: Any) -> Any:
    """``int`` for ``int | None`` and the like; the annotation itself otherwise."""
    if isinstance(annotation, types.UnionType) or typing.get_origin(annotation) is typing.Union:
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        return args[0] if len(args) == 1 else str
    return annotation


def add_arguments(parser: argparse.ArgumentParser | Any, command: str) -> None:
    """Add the flags of ``command`` (``"serve"`` or ``"controller"``) that `Settings` fields define.

    Every flag defaults to None (not given): the variable ``LODESTAR_<FIELD>``, then the field's default,
    apply. Lists are repeatable flags, booleans ``--x/--no-x``.
    """
    if command not in COMMANDS:
        raise ValueError(f"unknown command {command!r}: expected one of {', '.join(COMMANDS)}")
    for name, f, spec in _flag_fields(command):
        default = f.get_default(call_default_factory=True)
        shown = "none" if default in (None, [], "") else default
        env = f"LODESTAR_{name.upper()}"
        help_ = f"{f.description or name} (env {env}; default {shown})"
        kind = _scalar(f.annotation)
        kw: dict[str, Any] = {"dest": f"settings_{name}", "default": None, "help": help_}
        if kind is bool:
            parser.add_argument(spec["flag"], action=argparse.BooleanOptionalAction, **kw)
            continue
        if typing.get_origin(kind) is list:
            kw["action"] = "append"
        else:
            kw["type"] = kind if kind in (int, float) else str
        if spec.get("metavar"):
            kw["metavar"] = spec["metavar"]
        if spec.get("const") is not None:
            kw.update(nargs="?", const=spec["const"])
        parser.add_argument(spec["flag"], **kw)


def overrides(args: argparse.Namespace, command: str) -> dict[str, Any]:
    """``{field: value}`` for the flags of ``command`` that were given (for ``Settings(**...)``)."""
    out = {}
    for name, _f, _spec in _flag_fields(command):
        v = getattr(args, f"settings_{name}", None)
        if v is not None:
            out[name] = v
    return out


_CONSTRAINTS = {"greater_than": ("gt", ">"), "greater_than_equal": ("ge", ">="), "less_than": ("lt", "<"),
                "less_than_equal": ("le", "<=")}


def from_flags(args: argparse.Namespace, command: str, **extra: Any) -> Settings:
    """`Settings` from the environment, the flags of ``command`` that were given and ``extra``.

    Raises
    ------
    planning.errors.InvalidRequest
        One line naming the flag (or the ``LODESTAR_*`` variable) and what it must be.
    """
    from pydantic import ValidationError

    from planning.errors import InvalidRequest

    given = {**overrides(args, command), **extra}
    try:
        return Settings(**given)
    except ValidationError as exc:
        err = exc.errors()[0]
        name = str(err["loc"][0]) if err.get("loc") else "?"
        f = Settings.model_fields.get(name)
        spec = (f.json_schema_extra or {}).get("cli") if f is not None and isinstance(
            f.json_schema_extra, dict) else None
        what = spec["flag"] if spec and name in given else f"LODESTAR_{name.upper()}"
        kind = _CONSTRAINTS.get(err.get("type", ""))
        if kind is not None:
            unit = ""
            desc = (f.description or "") if f is not None else ""
            if desc.endswith("]") and "[" in desc:
                unit = " " + desc[desc.rindex("[") + 1:-1]
            bound = err.get("ctx", {}).get(kind[0])
            bound = f"{bound:g}" if isinstance(bound, int | float) else bound
            raise InvalidRequest(f"{what} must be {kind[1]} {bound}{unit}, "
                                 f"got {err.get('input')!r}") from None
        raise InvalidRequest(f"{what}: {err.get('msg', 'invalid')}, got {err.get('input')!r}") from None
