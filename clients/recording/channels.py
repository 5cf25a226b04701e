"""The one mapping from Lodestar's messages and Zenoh keys to Foxglove channels.

Both the MCAP writer and the live Foxglove WebSocket server log through the
channels named here, with the schemas and converters defined here, so a file
and a live connection show the same topics with the same contents.

Channels (frame ``map`` = Lodestar's world frame, metres, x right, y up)::

    topic                        schema                   from
    /lodestar/map                foxglove.Grid            the occupancy grid (cell value 100 blocked, 0 free)
    /lodestar/pose/{robot}       foxglove.PoseInFrame     lodestar/pose/{robot}; lodestar/poses/{fleet} rows
    /lodestar/robots             foxglove.SceneUpdate     every robot's footprint disc, heading arrow, label
    /lodestar/path/{robot}       foxglove.PosesInFrame    lodestar/path/{robot} (pruned global path)
    /lodestar/plan/{robot}       foxglove.PosesInFrame    lodestar/plan/{robot} (timed plan, positions)
    /lodestar/tracks/{source}    foxglove.SceneUpdate     lodestar/tracks/{source}: discs + velocity arrows
    /lodestar/cmd/{robot}        lodestar.Command (JSON)  lodestar/cmd/{robot}; rows of lodestar/cmds/{fleet}
    /lodestar/status/{robot}     lodestar.Status (JSON)   lodestar/status/{robot}
    /lodestar/goal/{robot}       foxglove.PoseInFrame     lodestar/goal/{robot}
    /lodestar/result             lodestar.Result (JSON)   a simulated run's metrics (scenario run only)

Messages are JSON (``message_encoding`` "json", schemas "jsonschema"), which
Foxglove reads for its well-known schemas as it reads protobuf; byte fields
(the grid's cells) are base64 strings, as the schemas declare. Times are
``{"sec", "nsec"}``; a recording's log times are nanoseconds: wall clock for
live runs, simulated time from 0 for ``scenario run``.
"""

from __future__ import annotations

import base64
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "CHANNELS", "FRAME", "SCHEMAS", "ChannelSpec", "command_message", "goal_message", "grid_message",
    "path_message", "pose_message", "robots_scene", "spec_for_topic", "stamp", "status_message",
    "topic_for_key", "tracks_scene",
]

#: Frame id of every message: Lodestar's world frame.
FRAME = "map"


@dataclass(frozen=True)
class ChannelSpec:
    """One kind of channel.

    Attributes
    ----------
    kind : str
        Short name ("pose", "map", ...).
    topic : str
        Topic pattern; ``{id}`` is the robot (or source) id.
    schema : str
        Schema name (a Foxglove well-known schema, or ``lodestar.*`` for Lodestar's own JSON).
    key : str or None
        Zenoh key expression it comes from (None: made by the recorder itself).
    """

    kind: str
    topic: str
    schema: str
    key: str | None

    def topic_for(self, ident: str = "") -> str:
        return self.topic.format(id=ident)


CHANNELS: tuple[ChannelSpec, ...] = (
    ChannelSpec("map", "/lodestar/map", "foxglove.Grid", None),
    ChannelSpec("pose", "/lodestar/pose/{id}", "foxglove.PoseInFrame", "lodestar/pose/*"),
    ChannelSpec("robots", "/lodestar/robots", "foxglove.SceneUpdate", None),
    ChannelSpec("path", "/lodestar/path/{id}", "foxglove.PosesInFrame", "lodestar/path/*"),
    ChannelSpec("plan", "/lodestar/plan/{id}", "foxglove.PosesInFrame", "lodestar/plan/*"),
    ChannelSpec("tracks", "/lodestar/tracks/{id}", "foxglove.SceneUpdate", "lodestar/tracks/*"),
    ChannelSpec("cmd", "/lodestar/cmd/{id}", "lodestar.Command", "lodestar/cmd/*"),
    ChannelSpec("status", "/lodestar/status/{id}", "lodestar.Status", "lodestar/status/*"),
    ChannelSpec("goal", "/lodestar/goal/{id}", "foxglove.PoseInFrame", "lodestar/goal/*"),
    ChannelSpec("result", "/lodestar/result", "lodestar.Result", None),
)
_BY_KIND = {c.kind: c for c in CHANNELS}


def spec(kind: str) -> ChannelSpec:
    """The `ChannelSpec` of ``kind`` (KeyError for an unknown kind)."""
    return _BY_KIND[kind]


def spec_for_topic(topic: str) -> ChannelSpec | None:
    """The `ChannelSpec` a recorded topic belongs to, or None for a foreign topic."""
    for c in CHANNELS:
        head = c.topic.split("{", 1)[0]
        if ("{" in c.topic and topic.startswith(head) and "/" not in topic[len(head):]
                and len(topic) > len(head)) or topic == c.topic:
            return c
    return None


def topic_for_key(key: str) -> tuple[ChannelSpec, str] | None:
    """``(spec, topic)`` for a per-robot Zenoh key (``lodestar/pose/r1`` -> ``/lodestar/pose/r1``).

    None for keys without a channel of their own (batches are split by the recorder, liveliness dropped).
    """
    parts = key.split("/")
    if len(parts) != 3 or parts[0] != "lodestar":
        return None
    c = _BY_KIND.get(parts[1])
    if c is None or c.key is None:
        return None
    return c, c.topic_for(parts[2])


# --------------------------------------------------------------------------- schemas (JSON Schema)

_TIME = {"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0},
                                          "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}
_COLOR = {"type": "object", "properties": {k: {"type": "number"} for k in "rgba"}}
_KV = {"type": "object", "properties": {"key": {"type": "string"}, "value": {"type": "string"}}}


def _obj(title: str, props: dict[str, Any]) -> dict[str, Any]:
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title, "type": "object",
            "properties": props}


_ARROW = {"type": "object", "properties": {
    "pose": _POSE, "shaft_length": {"type": "number"}, "shaft_diameter": {"type": "number"},
    "head_length": {"type": "number"}, "head_diameter": {"type": "number"}, "color": _COLOR}}
_CYLINDER = {"type": "object", "properties": {
    "pose": _POSE, "size": _VEC3, "bottom_scale": {"type": "number"}, "top_scale": {"type": "number"},
    "color": _COLOR}}
_LINE = {"type": "object", "properties": {
    "type": {"type": "integer", "description": "0 LINE_STRIP, 1 LINE_LOOP, 2 LINE_LIST"}, "pose": _POSE,
    "thickness": {"type": "number"}, "scale_invariant": {"type": "boolean"},
    "points": {"type": "array", "items": _VEC3}, "color": _COLOR,
    "colors": {"type": "array", "items": _COLOR}, "indices": {"type": "array", "items": {"type": "integer"}}}}
_TEXT = {"type": "object", "properties": {
    "pose": _POSE, "billboard": {"type": "boolean"}, "font_size": {"type": "number"},
    "scale_invariant": {"type": "boolean"}, "color": _COLOR, "text": {"type": "string"}}}
_ENTITY = {"type": "object", "properties": {
    "timestamp": _TIME, "frame_id": {"type": "string"}, "id": {"type": "string"}, "lifetime": _TIME,
    "frame_locked": {"type": "boolean"}, "metadata": {"type": "array", "items": _KV},
    "arrows": {"type": "array", "items": _ARROW}, "cubes": {"type": "array"},
    "spheres": {"type": "array"}, "cylinders": {"type": "array", "items": _CYLINDER},
    "lines": {"type": "array", "items": _LINE}, "triangles": {"type": "array"},
    "texts": {"type": "array", "items": _TEXT}, "models": {"type": "array"}}}

#: Schema name -> JSON Schema, following Foxglove's published JSON schemas for the well-known types.
SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.Grid": _obj("foxglove.Grid", {
        "timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE,
        "column_count": {"type": "integer"},
        "cell_size": {"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}}},
        "row_stride": {"type": "integer"}, "cell_stride": {"type": "integer"},
        "fields": {"type": "array", "items": {"type": "object", "properties": {
            "name": {"type": "string"}, "offset": {"type": "integer"},
            "type": {"type": "integer", "description": "1 UINT8 ... 8 FLOAT64"}}}},
        "data": {"type": "string", "contentEncoding": "base64"}}),
    "foxglove.PoseInFrame": _obj("foxglove.PoseInFrame", {
        "timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE}),
    "foxglove.PosesInFrame": _obj("foxglove.PosesInFrame", {
        "timestamp": _TIME, "frame_id": {"type": "string"}, "poses": {"type": "array", "items": _POSE}}),
    "foxglove.SceneUpdate": _obj("foxglove.SceneUpdate", {
        "deletions": {"type": "array", "items": {"type": "object", "properties": {
            "timestamp": _TIME, "type": {"type": "integer"}, "id": {"type": "string"}}}},
        "entities": {"type": "array", "items": _ENTITY}}),
    "lodestar.Command": _obj("lodestar.Command", {
        "t": {"type": "number", "description": "controller clock [s]"},
        "vx": {"type": "number", "description": "world-frame velocity x [m/s]"},
        "vy": {"type": "number", "description": "world-frame velocity y [m/s]"},
        "v": {"type": "number", "description": "diff-drive forward speed [m/s]"},
        "w": {"type": "number", "description": "diff-drive yaw rate [rad/s]"},
        "speed": {"type": "number", "description": "hypot(vx, vy) [m/s]"},
        "seq": {"type": ["integer", "null"]}, "state": {"type": ["string", "null"]},
        "worker": {"type": ["string", "null"]}}),
    "lodestar.Status": _obj("lodestar.Status", {
        "t": {"type": "number"}, "state": {"type": "string"}, "code": {"type": ["string", "null"]},
        "detail": {"type": ["string", "null"]}, "goal_id": {"type": ["string", "null"]},
        "distance": {"type": ["number", "null"]}, "waiting_for": {"type": ["string", "null"]}}),
    "lodestar.Result": _obj("lodestar.Result", {
        "name": {"type": "string"}, "mode": {"type": "string"}, "robots": {"type": "array"}}),
}


def schema_bytes(name: str) -> bytes:
    """The JSON Schema of ``name`` as UTF-8 bytes (what an MCAP schema record holds)."""
    return json.dumps(SCHEMAS[name], separators=(",", ":")).encode()


# --------------------------------------------------------------------------- converters (pure)


def stamp(t_s: float) -> dict[str, int]:
    """``{"sec", "nsec"}`` of a time [s] (>= 0; negative times are clipped to 0)."""
    ns = max(0, int(round(float(t_s) * 1e9)))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _pose(x: float, y: float, yaw: float = 0.0) -> dict[str, Any]:
    return {"position": {"x": float(x), "y": float(y), "z": 0.0},
            "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(0.5 * yaw), "w": math.cos(0.5 * yaw)}}


def _color(rgb: Sequence[float], a: float = 1.0) -> dict[str, float]:
    return {"r": float(rgb[0]), "g": float(rgb[1]), "b": float(rgb[2]), "a": float(a)}


def grid_message(occupied: np.ndarray, resolution: float, origin: tuple[float, float],
                 t_s: float = 0.0, unknown: np.ndarray | None = None) -> dict[str, Any]:
    """foxglove.Grid of an occupancy grid: one UINT8 field ``occupancy`` (0 free, 100 blocked, 255 unknown).

    ``occupied[j, i]`` (row j grows with y) is laid out row by row from the origin, as the Grid
    schema reads it (its first cell is at ``pose``, the lower-left corner of cell (0, 0)).
    """
    occ = np.asarray(occupied, bool)
    cells = np.where(occ, 100, 0).astype(np.uint8)
    if unknown is not None:
        cells[np.asarray(unknown, bool)] = 255
    h, w = cells.shape
    return {"timestamp": stamp(t_s), "frame_id": FRAME, "pose": _pose(origin[0], origin[1]),
            "column_count": int(w), "cell_size": {"x": float(resolution), "y": float(resolution)},
            "row_stride": int(w), "cell_stride": 1,
            "fields": [{"name": "occupancy", "offset": 0, "type": 1}],
            "data": base64.b64encode(np.ascontiguousarray(cells).tobytes()).decode()}


def grid_from_message(msg: dict[str, Any]) -> tuple[np.ndarray, float, tuple[float, float]]:
    """``(occupied (H, W) bool, resolution [m], origin (x, y) [m])`` of a `grid_message`.

    Unknown cells count as blocked.
    """
    w = int(msg["column_count"])
    raw = np.frombuffer(base64.b64decode(msg["data"]), np.uint8)
    if w <= 0 or raw.size % w:
        raise ValueError(f"grid: {raw.size} cells do not fill rows of {w}")
    cells = raw.reshape(-1, w)
    p = msg["pose"]["position"]
    return cells != 0, float(msg["cell_size"]["x"]), (float(p["x"]), float(p["y"]))


def pose_message(t_s: float, x: float, y: float, yaw: float) -> dict[str, Any]:
    """foxglove.PoseInFrame of a robot pose (world frame [m], yaw [rad] counter-clockwise from +x)."""
    return {"timestamp": stamp(t_s), "frame_id": FRAME, "pose": _pose(x, y, yaw)}


def goal_message(t_s: float, x: float, y: float) -> dict[str, Any]:
    """foxglove.PoseInFrame of a goal position [m]."""
    return pose_message(t_s, x, y, 0.0)


def path_message(t_s: float, points: Sequence[Sequence[float]]) -> dict[str, Any]:
    """foxglove.PosesInFrame of a path: each pose at a waypoint, heading along the next segment."""
    pts = np.asarray(points, float)
    pts = pts[:, :2] if pts.ndim == 2 else np.zeros((0, 2))
    poses = []
    for k in range(len(pts)):
        a, b = (pts[k], pts[k + 1]) if k + 1 < len(pts) else (pts[max(0, k - 1)], pts[k])
        yaw = math.atan2(b[1] - a[1], b[0] - a[0]) if (b != a).any() else 0.0
        poses.append(_pose(pts[k, 0], pts[k, 1], yaw))
    return {"timestamp": stamp(t_s), "frame_id": FRAME, "poses": poses}


def _entity(t_s: float, ident: str, **parts: Any) -> dict[str, Any]:
    e = {"timestamp": stamp(t_s), "frame_id": FRAME, "id": ident, "lifetime": {"sec": 0, "nsec": 0},
         "frame_locked": False, "metadata": [], "arrows": [], "cubes": [], "spheres": [], "cylinders": [],
         "lines": [], "triangles": [], "texts": [], "models": []}
    e.update(parts)
    return e


def _disc(x: float, y: float, r: float, rgb: Sequence[float], a: float,
          height: float = 0.1) -> dict[str, Any]:
    return {"pose": _pose(x, y), "size": {"x": 2 * r, "y": 2 * r, "z": height}, "bottom_scale": 1.0,
            "top_scale": 1.0, "color": _color(rgb, a)}


def _arrow(x: float, y: float, yaw: float, length: float, rgb: Sequence[float]) -> dict[str, Any]:
    length = max(length, 1e-3)
    return {"pose": _pose(x, y, yaw), "shaft_length": 0.7 * length, "shaft_diameter": 0.05,
            "head_length": 0.3 * length, "head_diameter": 0.12, "color": _color(rgb)}


def _text(x: float, y: float, text: str) -> dict[str, Any]:
    return {"pose": _pose(x, y), "billboard": True, "font_size": 12.0, "scale_invariant": True,
            "color": _color((1, 1, 1)), "text": text}


#: Robot disc colour per state (RGB 0..1); others blue.
STATE_COLORS = {"reached": (0.17, 0.63, 0.17), "stuck": (0.84, 0.15, 0.16), "failed": (0.84, 0.15, 0.16),
                "waiting": (1.0, 0.5, 0.05), "stale": (0.5, 0.5, 0.5)}


def robots_scene(t_s: float, ids: Sequence[str], xy: np.ndarray, yaw: np.ndarray, radius: np.ndarray,
                 states: Sequence[str | None] | None = None) -> dict[str, Any]:
    """foxglove.SceneUpdate with one entity per robot: its footprint disc [m], heading arrow and id.

    ``xy`` (N, 2) [m], ``yaw`` (N,) [rad], ``radius`` (N,) [m]; rows with a NaN position are left out.
    """
    ents = []
    for k, rid in enumerate(ids):
        x, y = float(xy[k, 0]), float(xy[k, 1])
        if not (math.isfinite(x) and math.isfinite(y)):
            continue
        r = float(radius[k])
        st = states[k] if states is not None else None
        rgb = STATE_COLORS.get(st or "", (0.12, 0.47, 0.71))
        label = rid if not st else f"{rid} {st}"
        ents.append(_entity(t_s, rid, cylinders=[_disc(x, y, r, rgb, 0.8)],
                            arrows=[_arrow(x, y, float(yaw[k]), 1.5 * r, (1, 1, 1))],
                            texts=[_text(x, y + r + 0.2, label)],
                            metadata=[{"key": "radius", "value": repr(r)}]))
    return {"deletions": [], "entities": ents}


def robots_from_scene(msg: dict[str, Any]) -> dict[str, tuple[float, float, float]]:
    """``{robot: (x, y, radius)}`` of a `robots_scene` message."""
    out = {}
    for e in msg.get("entities", []):
        if not e.get("cylinders"):
            continue   # not a disc entity (another tool's scene on the topic)
        c = e["cylinders"][0]
        p = c["pose"]["position"]
        out[e["id"]] = (float(p["x"]), float(p["y"]), 0.5 * float(c["size"]["x"]))
    return out


def tracks_scene(t_s: float, tracks: Sequence[Any]) -> dict[str, Any]:
    """foxglove.SceneUpdate of moving obstacles: a red disc [m] and a velocity arrow (length: 1 s of travel)
    per track; ``tracks`` are objects with ``id, x, y, vx, vy, radius`` (`clients.protocol.Track`)."""
    ents = []
    for tr in tracks:
        sp = math.hypot(tr.vx, tr.vy)
        arrows = [_arrow(tr.x, tr.y, math.atan2(tr.vy, tr.vx), sp, (1, 0.6, 0.6))] if sp > 1e-9 else []
        disc = _disc(tr.x, tr.y, tr.radius, (0.84, 0.15, 0.16), 0.7)
        ents.append(_entity(t_s, str(tr.id), cylinders=[disc],
                            arrows=arrows, texts=[_text(tr.x, tr.y + tr.radius + 0.2, str(tr.id))],
                            metadata=[{"key": "vx", "value": repr(float(tr.vx))},
                                      {"key": "vy", "value": repr(float(tr.vy))}]))
    # Entities without lifetime stay until replaced: tracks that vanished are deleted by replacing all.
    return {"deletions": [{"timestamp": stamp(t_s), "type": 1, "id": ""}], "entities": ents}


def tracks_from_scene(msg: dict[str, Any]) -> dict[str, tuple[float, float, float]]:
    """``{track: (x, y, radius)}`` of a `tracks_scene` message."""
    return robots_from_scene(msg)


def command_message(t: float, vx: float, vy: float, v: float, w: float, seq: int | None = None,
                    state: str | None = None, worker: str | None = None) -> dict[str, Any]:
    """lodestar.Command: the command's fields (world frame, m/s and rad/s) plus its ``speed`` [m/s]."""
    return {"t": float(t), "vx": float(vx), "vy": float(vy), "v": float(v), "w": float(w),
            "speed": math.hypot(vx, vy), "seq": seq, "state": state, "worker": worker}


def status_message(st: Any) -> dict[str, Any]:
    """lodestar.Status of a `clients.protocol.Status`."""
    return {"t": st.t, "state": str(st.state), "code": st.code, "detail": st.detail, "goal_id": st.goal_id,
            "distance": st.distance, "waiting_for": st.waiting_for}
