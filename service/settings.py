"""Service configuration: one pydantic-settings class, filled from flags and ``LODESTAR_*`` variables.

Every field can be set from the environment with the ``LODESTAR_`` prefix
(``LODESTAR_DATA_DIR=/srv/lodestar``, ``LODESTAR_MAX_CELLS=4000000``; list
fields take JSON, ``LODESTAR_ZENOH_LISTEN='["tcp/0.0.0.0:7447"]'``). Flags of
``lodestar serve`` override the environment. The API token is read from
``LODESTAR_API_TOKEN`` (or the variable named by ``--token-env``) and is never
printed or logged.
"""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path
from typing import Any

import platformdirs
from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from planning.grid import DEFAULT_MAX_CELLS

__all__ = ["Settings", "default_data_dir", "get_settings"]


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
    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    workers: int = Field(1, ge=1, le=64, description="uvicorn worker processes")
    data_dir: Path = Field(default_factory=default_data_dir, description="holds maps.sqlite3")
    api_token: SecretStr | None = Field(None, description="when set, requests need Bearer auth")
    max_cells: int = Field(DEFAULT_MAX_CELLS, ge=1, description="largest map accepted [cells]")
    max_body_bytes: int = Field(64 * 1024 * 1024, ge=1024, description="largest request body [bytes]")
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
                              description="threads that run plans off the event loop")
    max_timeout_ms: float = Field(60_000.0, gt=0, description="cap on timeout_ms [ms]")
    access_log: bool = Field(True, description="one JSON line per request on the 'lodestar.access' logger")

    # -- controller node (service/node.py, hosted in the lifespan) --------------
    controller: bool = Field(False, description="run the Zenoh controller node inside the service")
    zenoh_listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    zenoh_connect: list[str] = Field(default_factory=list,
                                     description="join this Zenoh network instead of running a router")
    zenoh_config: str | None = Field(None, description="Zenoh JSON5 configuration file")
    rate_hz: float = Field(20.0, gt=0, le=1000, description="controller rate [Hz]")
    default_map: str | None = Field(None, description="map id or map file the controller uses by default")
    # (controller-node options read by service.node.NodeOptions.from_settings)
    pose_timeout_s: float = Field(0.5, gt=0, description="a pose older than this makes its robot stale [s]")
    track_ttl_s: float = Field(1.0, gt=0, description="tracks not refreshed within this are dropped [s]")
    robot_radius: float = Field(0.2, gt=0, description="robot radius when a goal gives none [m]")
    max_speed: float = Field(0.5, gt=0, description="speed limit when a goal gives none [m/s]")
    kinematics: str = Field("holonomic", pattern="^(holonomic|diff-drive)$",
                            description="kinematics when a goal gives none")
    controller_mode: str | None = Field(None, description="apf, guided, elliptic or predictive")
    safety: bool = Field(True, description="the controller's safety layer (planning.safety), in every mode")
    coordination: bool = Field(True, description="fleet traffic coordination (planning.traffic): robots take "
                               "turns in passages too narrow for two; every mode but apf")
    ros2: bool = Field(False, description="the controller also speaks ROS 2 messages over Zenoh "
                       "(zenoh-bridge-ros2dds keys {robot}/odom, goal_pose, cmd_vel, plan)")
    record: str | None = Field(None, description="record the controller's Zenoh topics to this MCAP file")
    foxglove: int | None = Field(None, ge=0, le=65535,
                                 description="serve the controller's topics live to Foxglove on this port")
    # (admission control and health of the node: docs/node-admission.md)
    max_robots: int = Field(1000, ge=1, description="robots the controller serves at once; one more is "
                            "refused with a failed status ROBOT_LIMIT")
    goal_budget: int = Field(200, ge=1, description="goals the controller takes per tick (the rest wait)")
    no_pose_timeout_s: float = Field(10.0, gt=0, description="a robot with a goal but no pose this long "
                                     "is forgotten [s]")
    forget_after_s: float = Field(60.0, gt=0, description="a robot without a pose this long, in any "
                                  "state, is forgotten [s]")
    watchdog_s: float = Field(1.0, gt=0, description="no controller tick for this long (at least 3 "
                              "periods) withdraws its liveliness token and makes /healthz answer 503 [s]")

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
