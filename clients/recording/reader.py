"""Reading a Lodestar MCAP recording back: messages per channel, the run rebuilt as a `SimLog`, a summary.

Collisions are judged by the simulator's own rule (`planning.simulate.compute_metrics`) on the
run rebuilt from the recorded map, robot discs (``/lodestar/robots``) and obstacle discs
(``/lodestar/tracks/*``), so a replayed live run and a simulated one are judged alike.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from clients.recording.channels import grid_from_message, robots_from_scene, spec_for_topic, tracks_from_scene

__all__ = ["Recording", "RecordingFormatError", "read_recording", "summarize"]


class RecordingFormatError(ValueError):
    """The file is not a readable MCAP recording (missing, truncated, foreign messages)."""


@dataclass
class Recording:
    """Every message of a recording, decoded.

    Attributes
    ----------
    messages : dict of str to list of (int, dict)
        Topic -> ``(log_time [ns], message)`` in log-time order.
    schemas : dict of str to str
        Topic -> schema name.
    foreign : dict of str to int
        Topic -> messages not in JSON (another tool's channels in the file), counted, not decoded.
    """

    messages: dict[str, list[tuple[int, dict[str, Any]]]] = field(default_factory=dict)
    schemas: dict[str, str] = field(default_factory=dict)
    foreign: dict[str, int] = field(default_factory=dict)

    def topics(self, kind: str) -> list[str]:
        """Recorded topics of a channel kind ("pose", "tracks", ...), sorted."""
        return sorted(t for t in self.messages if (c := spec_for_topic(t)) is not None and c.kind == kind)

    @property
    def start_ns(self) -> int:
        return min((m[0][0] for m in self.messages.values() if m), default=0)

    @property
    def end_ns(self) -> int:
        return max((m[-1][0] for m in self.messages.values() if m), default=0)


def read_recording(path: str | Path) -> Recording:
    """Decode every JSON message of the MCAP file ``path``.

    Raises
    ------
    RecordingFormatError
        If the file is missing, not MCAP, or holds a message that is not JSON.
    """
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    p = Path(path)
    if not p.is_file():
        raise RecordingFormatError(f"{str(p)!r}: no such file")
    rec = Recording()
    msgs: dict[str, list] = defaultdict(list)
    try:
        with open(p, "rb") as f:
            if f.read(8) != b"\x89MCAP0\r\n":
                raise RecordingFormatError(f"{str(p)!r} is not an MCAP file (bad magic)")
            f.seek(0)
            reader = make_reader(f)
            for schema, channel, message in reader.iter_messages(log_time_order=True):
                if channel.message_encoding != "json":
                    rec.foreign[channel.topic] = rec.foreign.get(channel.topic, 0) + 1
                    continue
                try:
                    obj = json.loads(message.data)
                except (UnicodeDecodeError, ValueError) as exc:
                    raise RecordingFormatError(f"{str(p)!r}: topic {channel.topic}: message at "
                                               f"{message.log_time} ns is not JSON: {exc}") from None
                msgs[channel.topic].append((int(message.log_time), obj))
                if schema is not None:
                    rec.schemas[channel.topic] = schema.name
    except RecordingFormatError:
        raise
    except (McapError, OSError, EOFError, ValueError, KeyError) as exc:
        raise RecordingFormatError(f"{str(p)!r}: cannot read MCAP: {type(exc).__name__}: {exc}") from None
    rec.messages = dict(msgs)
    return rec


def _hold(times: np.ndarray, samples: list[tuple[int, dict[str, tuple[float, float, float]]]],
          ids: list[str], max_age_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """Positions (T, N, 2) and radii (N,) of ``ids`` at ``times`` [ns], each the last sample at or before
    (NaN when none or older than ``max_age_ns``)."""
    pos = np.full((len(times), len(ids), 2), np.nan)
    radius = np.zeros(len(ids))
    col = {i: k for k, i in enumerate(ids)}
    st = np.asarray([s[0] for s in samples], np.int64)
    idx = np.searchsorted(st, times, side="right") - 1
    for k, j in enumerate(idx):
        if j < 0 or times[k] - st[j] > max_age_ns:
            continue
        for ident, (x, y, r) in samples[j][1].items():
            q = col[ident]
            pos[k, q] = (x, y)
            radius[q] = max(radius[q], r)
    return pos, radius


def rebuild(rec: Recording) -> tuple[Any, Any] | None:
    """``(scenario, SimLog)`` of the recorded run, or None without a map or robot scenes.

    Samples are the ``/lodestar/robots`` scenes; obstacles hold their last disc for 0.5 s.
    """
    from planning.grid import OccupancyGrid
    from planning.scenario import Scenario
    from planning.simulate import SimLog

    maps = rec.messages.get("/lodestar/map")
    scenes = rec.messages.get("/lodestar/robots")
    if not maps or not scenes:
        return None
    occ, res, origin = grid_from_message(maps[-1][1])
    grid = OccupancyGrid(occ, resolution=res, origin=origin)
    t0 = scenes[0][0]
    times = np.asarray([s[0] for s in scenes], np.int64)
    robot_samples = [(ts, robots_from_scene(m)) for ts, m in scenes]
    ids = sorted({i for _, d in robot_samples for i in d})
    pos, radius = _hold(times, robot_samples, ids, max_age_ns=0)
    tr_samples: list[tuple[int, dict]] = []
    for topic in rec.topics("tracks"):
        src = topic.rsplit("/", 1)[1]
        tr_samples += [(ts, {f"{src}/{k}": v for k, v in tracks_from_scene(m).items()})
                       for ts, m in rec.messages[topic]]
    tr_samples.sort(key=lambda s: s[0])
    tids = sorted({i for _, d in tr_samples for i in d})
    if tr_samples:
        # one source may publish while another is silent: merge by holding each source's last message
        merged: list[tuple[int, dict]] = []
        cur: dict[str, dict] = {}
        for ts, d in tr_samples:
            src = next(iter(d)).split("/", 1)[0] if d else None
            if src is not None:
                cur[src] = d
            merged.append((ts, {k: v for dd in cur.values() for k, v in dd.items()}))
        tpos, tradius = _hold(times, merged, tids, max_age_ns=500_000_000)
    else:
        tpos, tradius = np.zeros((len(times), 0, 2)), np.zeros(0)
    n = len(ids)
    last = np.asarray([pos[np.isfinite(pos[:, q, 0]), q][-1] if np.isfinite(pos[:, q, 0]).any()
                       else (math.nan, math.nan) for q in range(n)]).reshape(n, 2)
    log = SimLog(t=(times - t0) / 1e9, robot_ids=ids, robot_radius=radius, goal=last, pos=pos,
                 cmd=np.full_like(pos, np.nan), att=np.full_like(pos, np.nan), track_ids=tids,
                 track_radius=tradius, track_pos=tpos, track_start=np.full(len(tids), np.nan),
                 state=np.zeros((len(times), n), np.int64))
    sc = Scenario(name="recording", grid=grid, dt=float(np.median(np.diff(log.t))) if len(times) > 1 else 0.1,
                  duration=float(log.t[-1]), mode="elliptic", rate_hz=10.0)
    return sc, log


def summarize(rec: Recording) -> dict[str, Any]:
    """Robots, duration [s], messages per channel and collisions (by kind, per robot) of a recording."""
    from planning.simulate import compute_metrics

    robots = sorted(t.rsplit("/", 1)[1] for t in rec.topics("pose"))
    out: dict[str, Any] = {
        "robots": robots,
        "duration_s": round((rec.end_ns - rec.start_ns) / 1e9, 3),
        "messages": dict(sorted({**{t: len(m) for t, m in rec.messages.items()}, **rec.foreign}.items())),
        "schemas": dict(sorted(rec.schemas.items())),
        "collisions": None,
    }
    try:
        built = rebuild(rec)
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise RecordingFormatError(f"cannot rebuild the run: a message lacks a field: {type(exc).__name__}: "
                                   f"{exc}") from None
    if built is not None:
        sc, log = built
        metrics = compute_metrics(sc, log, goal_tolerance=0.0)
        per = {m.id: {"wall": m.wall_collisions, "robot": m.robot_collisions,
                      "obstacle": m.obstacle_collisions} for m in metrics}
        totals = {k: sum(p[k] for p in per.values()) for k in ("wall", "robot", "obstacle")}
        seps = [m.min_separation for m in metrics if m.min_separation is not None]
        out["collisions"] = {"total": totals, "robots_collided": sorted(m.id for m in metrics if m.collided),
                             "per_robot": per, "min_separation": min(seps) if seps else None,
                             "samples": len(log.t)}
    results = rec.messages.get("/lodestar/result")
    if results:
        out["result"] = results[-1][1]
    return out
