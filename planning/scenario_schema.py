"""The one schema of scenario and fleet task files: msgspec Structs, their JSON Schema, key-path errors.

Every structural rule of a scenario file (docs/architecture.md section 7) and of a fleet
task file (``lodestar fleet --goals FILE``) lives in the Structs below: which
keys exist, which are required, their types and bounds. `decode` checks a
document against a Struct in one pass (strict: no unknown keys, no bool for a
number, no string for a number, only finite numbers) and turns msgspec's
error into one line that names the key path, e.g.
``robots[2].goal: must be [x, y] (two finite numbers), got [1, 2, 3]``.
`json_schema` is the published JSON Schema (docs/scenario-format.md), generated
from the same Structs. What needs the map or other keys (a start on a free
cell, an obstacle's spawn robot, one of ``velocity`` / ``waypoints``) is
checked by `planning.scenario.load_scenario` after decoding.

"A finite number that is not a bool" is `Finite` (and its bounded forms):
nowhere else.
"""

from __future__ import annotations

import json
import math
import re
import sys
from typing import Annotated, Any, TypeVar

import msgspec

from planning.errors import InvalidRequest
from planning.vocabulary import Kinematics

__all__ = [
    "ControllerSection",
    "Finite",
    "MapSection",
    "ObstacleSection",
    "Point",
    "RobotSection",
    "ScenarioFile",
    "SpawnSection",
    "TaskFile",
    "TaskRobot",
    "TriggerSection",
    "decode",
    "json_schema",
    "schema_block",
]

T = TypeVar("T")

_MAX = sys.float_info.max
#: A finite number (JSON integers accepted; bools, strings, NaN and inf refused).
Finite = Annotated[float, msgspec.Meta(ge=-_MAX, le=_MAX, description="a finite number")]
#: A finite number > 0.
Positive = Annotated[float, msgspec.Meta(gt=0, le=_MAX, description="a finite number > 0")]
#: A world point [m].
Point = Annotated[tuple[Finite, Finite], msgspec.Meta(description="[x, y], world frame [m]")]
Rect = Annotated[tuple[Finite, Finite, Finite, Finite],
                 msgspec.Meta(description="[x0, y0, x1, y1], world frame [m]")]
Name = Annotated[str, msgspec.Meta(min_length=1, max_length=200)]

_STRUCT = dict(forbid_unknown_fields=True, omit_defaults=True, kw_only=True)


class MapSection(msgspec.Struct, **_STRUCT):
    """An inline map: ``width`` x ``height`` metres at ``resolution``, ``rects`` blocked."""

    width: Annotated[Positive, msgspec.Meta(description="world width [m]")]
    height: Annotated[Positive, msgspec.Meta(description="world height [m]")]
    resolution: Annotated[Positive, msgspec.Meta(description="cell size [m]")]
    origin: Point = (0.0, 0.0)
    rects: list[Rect] = []


class ControllerSection(msgspec.Struct, **_STRUCT):
    """The controller: local controller plugin and mode (registered names), rate, parameter overrides."""

    plugin: Annotated[Name, msgspec.Meta(
        description="local controller (planning.control.make_controller); default improved-apf")] \
        | None = None
    mode: Annotated[Name, msgspec.Meta(description="controller mode (planning.control MODES)")] = "elliptic"
    rate_hz: Annotated[Positive, msgspec.Meta(description="controller rate [Hz]; default 1 / dt")] \
        | None = None
    params: Annotated[dict[str, Any], msgspec.Meta(
        description="ControllerParams overrides, checked by ControllerParams.from_dict")] = {}


class RobotSection(msgspec.Struct, **_STRUCT):
    """A robot: a disc of ``radius`` [m] driving from ``start`` to ``goal``."""

    id: Name
    start: Point
    goal: Point
    max_speed: Annotated[Positive, msgspec.Meta(description="[m/s]")] = 0.5
    radius: Annotated[Positive, msgspec.Meta(description="[m]")] = 0.2
    kinematics: Kinematics = Kinematics.HOLONOMIC
    planner: Annotated[Name, msgspec.Meta(description="global planner (planning.planners); default astar")] \
        | None = None


class SpawnSection(msgspec.Struct, **_STRUCT):
    """Where an obstacle appears when its trigger fires: ``offset`` [m] from robot ``relative_to``."""

    relative_to: Name
    offset: Point = (0.0, 0.0)


class TriggerSection(msgspec.Struct, **_STRUCT):
    """When an obstacle starts: every given condition holds at once."""

    robot: Name | None = None
    x_ge: Finite | None = None
    x_le: Finite | None = None
    y_ge: Finite | None = None
    y_le: Finite | None = None
    t_ge: Annotated[Finite, msgspec.Meta(description="simulation time [s]")] | None = None


class ObstacleSection(msgspec.Struct, **_STRUCT):
    """A scripted obstacle: one of start / spawn / waypoints, one of velocity / (waypoints + speed)."""

    id: Name
    radius: Annotated[Positive, msgspec.Meta(description="[m]")]
    start: Point | None = None
    spawn: SpawnSection | None = None
    velocity: Annotated[Point, msgspec.Meta(description="[vx, vy] [m/s]")] | None = None
    waypoints: Annotated[list[Point], msgspec.Meta(min_length=1)] | None = None
    speed: Annotated[Positive, msgspec.Meta(description="[m/s], with waypoints")] | None = None
    loop: bool = False
    trigger: TriggerSection | None = None


class ScenarioFile(msgspec.Struct, **_STRUCT):
    """A scenario file (docs/architecture.md section 7; docs/scenario-format.md)."""

    name: Name
    robots: Annotated[list[RobotSection], msgspec.Meta(min_length=1)]
    map: MapSection | None = None
    map_file: Annotated[Name, msgspec.Meta(description="a map file, relative to the scenario")] | None = None
    dt: Annotated[Positive, msgspec.Meta(description="simulation step [s]")] = 0.025
    duration: Annotated[Positive, msgspec.Meta(description="longest simulated time [s]")] = 600.0
    controller: ControllerSection | None = None
    obstacles: list[ObstacleSection] = []


class TaskRobot(msgspec.Struct, **_STRUCT):
    """A robot of a fleet task file: where it starts and the goal it is sent to (world [m])."""

    start: Point
    goal: Point
    id: Name | None = None
    yaw: Annotated[Finite, msgspec.Meta(description="initial heading [rad]")] = 0.0
    kinematics: Kinematics = Kinematics.HOLONOMIC
    max_speed: Annotated[Positive, msgspec.Meta(description="[m/s]")] = 0.5
    radius: Annotated[Positive, msgspec.Meta(description="[m]")] = 0.2


class TaskFile(msgspec.Struct, **_STRUCT):
    """A fleet task file: ``{"robots": [...]}`` (a bare list of robots is read as that)."""

    robots: Annotated[list[TaskRobot], msgspec.Meta(min_length=1)]


# --------------------------------------------------------------------------- errors

_CHOICES = {"kinematics": [k.value for k in Kinematics]}
_SHAPES = {2: "[x, y] (two finite numbers)", 4: "[x0, y0, x1, y1] (four finite numbers)"}
_MSG = re.compile(r"^(?P<msg>.*?)(?: - at `\$(?P<path>[^`]*)`)?$", re.S)


def _value_at(doc: Any, path: str) -> Any:
    """The value of ``doc`` at a msgspec path such as ``.robots[2].goal`` (None when absent)."""
    node = doc
    for name, index in re.findall(r"\.([^.\[]+)|\[(\d+)\]", path):
        try:
            node = node[int(index)] if index else node[name]
        except (KeyError, IndexError, TypeError):
            return None
    return node


def _shown(v: Any) -> str:
    try:
        text = json.dumps(v, allow_nan=True)
    except (TypeError, ValueError):
        text = repr(v)
    return text if len(text) <= 80 else text[:77] + "..."


def _explain(msg: str, path: str, doc: Any) -> str:
    key = path.lstrip(".")
    where = key or "scenario"
    value = _value_at(doc, path)
    msg = msg.replace(" | null`", "`")  # an optional key's error is the same as a required one's
    if msg == "Number out of range" or (isinstance(value, float) and not math.isfinite(value)):
        return f"{where}: must be a finite number, got {_shown(value)}"
    if m := re.match(r"Object contains unknown field `(.+)`", msg):
        return f"{key + '.' if key else ''}{m[1]}: unknown key"
    if m := re.match(r"Object missing required field `(.+)`", msg):
        return f"{key + '.' if key else ''}{m[1]}: missing required key"
    if msg.startswith("Invalid enum value"):
        last = re.sub(r"\[\d+\]$", "", key).rsplit(".", 1)[-1]
        choices = _CHOICES.get(last)
        return f"{where}: {value!r} is not one of {', '.join(choices)}" if choices else f"{where}: {msg}"
    if m := re.match(r"Expected `array` of length (\d+)", msg):
        shape = _SHAPES.get(int(m[1]), f"a list of {m[1]}")
        return f"{where}: must be {shape}, got {_shown(value)}"
    if re.match(r"Expected `array` of length >= 1", msg):
        return f"{where}: must be a non-empty list, got {_shown(value)}"
    if m := re.match(r"Expected `float` (>=|>|<=|<) (\S+)", msg):
        bound = float(m[2])
        if abs(bound) == _MAX:
            return f"{where}: must be a finite number, got {_shown(value)}"
        return f"{where}: must be {m[1]} {bound:g}, got {_shown(value)}"
    if msg.startswith("Expected `float`"):
        return f"{where}: must be a finite number, got {_shown(value)}"
    if msg.startswith("Expected `str` of length >= 1"):
        return f"{where}: must be a non-empty string"
    if msg.startswith("Expected `str` of length <="):
        return f"{where}: must be at most 200 characters"
    if msg.startswith("Expected `str`"):
        return f"{where}: must be a non-empty string, got {_shown(value)}"
    if msg.startswith("Expected `bool`"):
        return f"{where}: must be true or false, got {_shown(value)}"
    if msg.startswith("Expected `object`"):
        return f"{where}: must be an object, got {_shown(value)}"
    if m := re.match(r"Expected `array`, got `(\w+)`", msg):
        last = re.sub(r"\[\d+\]$", "", key).rsplit(".", 1)[-1]
        point = last in ("start", "goal", "origin", "offset", "velocity") or re.search(r"points\[\d+\]$", key)
        rect = re.search(r"rects\[\d+\]$", key)
        what = _SHAPES[2] if point else (_SHAPES[4] if rect else "a list")
        return f"{where}: must be {what}, got {_shown(value)}"
    return f"{where}: {msg}"


def decode(doc: Any, kind: type[T], *, source: str | None = None) -> T:
    """``doc`` (JSON bytes/str, or an already parsed object) checked against the Struct ``kind``.

    Raises
    ------
    InvalidRequest
        One line naming the key path and the problem, prefixed by ``source``
        for JSON text that does not parse.

    Examples
    --------
    >>> decode({"robots": [{"start": [0, 0], "goal": [1, True]}]}, TaskFile)
    Traceback (most recent call last):
    ...
    planning.errors.InvalidRequest: robots[0].goal[1]: must be a finite number, got true
    >>> decode({"robots": [{"start": [0, 0], "goal": [1, 2, 3]}]}, TaskFile)
    Traceback (most recent call last):
    ...
    planning.errors.InvalidRequest: robots[0].goal: must be [x, y] (two finite numbers), got [1, 2, 3]
    """
    if isinstance(doc, bytes | bytearray | str):
        from planning.parsers import parse_json

        doc = parse_json(doc, source=source or "JSON", error=InvalidRequest)
    try:
        return msgspec.convert(doc, kind, strict=True)
    except msgspec.ValidationError as exc:
        m = _MSG.match(str(exc))
        raise InvalidRequest(_explain(m["msg"], m["path"] or "", doc)) from None


def json_schema(kind: type = ScenarioFile) -> dict[str, Any]:
    """The JSON Schema (2020-12) of ``kind``, generated by msgspec from the Structs above."""
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", **msgspec.json.schema(kind)}


#: The marker before each published schema in docs/scenario-format.md, by Struct.
DOC_MARKERS = {ScenarioFile: "<!-- schema: ScenarioFile -->", TaskFile: "<!-- schema: TaskFile -->"}


def schema_block(kind: type) -> str:
    """The published form of ``kind``'s schema: its marker and a fenced JSON block (indent 2, sorted keys)."""
    text = json.dumps(json_schema(kind), indent=2, sort_keys=True)
    return f"{DOC_MARKERS[kind]}\n```json\n{text}\n```\n"
