"""One traffic coordinator for a group of controller workers: its leader, its messages, its rebuild.

With several controller workers (docs/sharding.md) each robot is served by one worker, but turns in a
passage one robot wide must be taken among *all* robots that may meet there. So the group's fleet traffic
coordination (`planning.traffic.Coordinator` on the thread of `service.coordination.NodeTraffic`) runs on
exactly one worker, the **traffic leader**: the rendezvous owner of the fixed key `LEADER_KEY` among the
live workers of the group (`leader`, the rule of `clients.ownership`, so every worker names the same leader
from the same liveliness tokens, with no election protocol; when the leader dies or hangs its token goes
and the next owner of the key leads).

What travels (msgspec JSON, every message names its sender):

- to the leader, on ``lodestar/traffic/lead/[{group}/]{leader}`` (`LeaderMsg`): a robot's new route
  (``goal``: the global plan, after it was planned by its owner), a controller replan (``replan``), a robot
  forgotten (``remove``), and after every membership change the owner's whole table (``sync``: each robot's
  route, generation, position and whether it was holding, with the membership the owner saw);
- back from the leader, on ``lodestar/traffic/turns/[{group}/]{worker}`` (`TurnsMsg`): the path changes of
  that worker's robots (hold at a wait point / go, with the timed plan, times relative to the message) and
  who of them waits for whom (state ``waiting``). An owner applies only its current leader's messages.
- Positions are not sent: the leader reads the other workers' robots from their ``lodestar/peers/{worker}``
  messages, which already travel every tick (`service.sharding`).

With one worker the leader is that worker and nothing leaves the process (no extra hop, no message).

Rebuild. After a membership change the leader (new, or the same one: a woken worker's state may be stale)
holds every decision until each live worker's ``sync`` for that membership has arrived (at most
`SYNC_TIMEOUT_S`), then forgets all turns and registers every robot again from its route cut at its
current position (`trim_route`), in `rebuild_order`: robots already inside a passage first (so they keep
it: a route that starts inside a passage holds it at once), then robots that were going, then robots that
were holding; a robot's request time is its place in that order. Meanwhile every robot keeps the path it
had: a held robot stays at its wait point, a granted one goes on, nobody is granted anything new.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Callable, Iterable
from typing import Annotated, Any, Literal

import msgspec
import numpy as np

from clients import ownership
from clients.protocol import ProtocolError
from clients.protocol.keys import ID_PATTERN, traffic_lead_key, traffic_turns_key

__all__ = ["LEADER_KEY", "SYNC_TIMEOUT_S", "LeaderMsg", "RouteMsg", "TrafficShare", "TurnsMsg", "UpdateMsg",
           "decode_leader", "decode_turns", "leader", "rebuild_order", "trim_route"]

log = logging.getLogger("lodestar.traffic")

#: The rendezvous key whose owner among the live workers leads the group's traffic.
LEADER_KEY = "traffic"
#: A leader waits at most this long [s] after a membership change for every worker's sync before it rebuilds.
SYNC_TIMEOUT_S = 1.0
#: Largest traffic message accepted [bytes] (a sync of 2000 robots with 30-point routes: about 1.5 MB).
MAX_TRAFFIC_BYTES = 8 << 20

Id = Annotated[str, msgspec.Meta(pattern=ID_PATTERN)]
MapId = Annotated[str, msgspec.Meta(min_length=1, max_length=128)]
Point = tuple[float, float]


class RouteMsg(msgspec.Struct, array_like=True, frozen=True):
    """A robot's route as its owner knows it (world frame of ``map_id``: m, m/s).

    ``route`` (K, 2) from its start to its goal; ``generation`` the owner's goal generation (the leader
    echoes it); ``x, y`` where the robot is; ``hold`` whether its controller path last ended at a wait point.
    """

    robot: Id
    map_id: MapId
    generation: int
    route: list[Point]
    max_speed: float
    radius: float
    x: float = 0.0
    y: float = 0.0
    hold: bool = False


class LeaderMsg(msgspec.Struct, frozen=True):
    """Worker ``sender`` to the traffic leader: ``kind`` ``goal`` / ``replan`` (``routes``: one route),
    ``remove`` (``robots``), ``sync`` (``routes``: all of the sender's robots; ``members``: the live workers
    it saw)."""

    sender: Id
    kind: Literal["goal", "replan", "remove", "sync"]
    routes: list[RouteMsg] = []
    robots: list[Id] = []
    members: list[Id] = []
    v: int = 1


class UpdateMsg(msgspec.Struct, array_like=True, frozen=True):
    """A new controller path (K, 2) [m] for ``robot``; ``hold`` when it ends at a wait point; ``plan`` the
    timed plan (x [m], y [m], t [s] after the message was sent)."""

    robot: Id
    map_id: MapId
    generation: int
    path: list[Point]
    hold: bool
    plan: list[tuple[float, float, float]]
    new_goal: bool


class TurnsMsg(msgspec.Struct, frozen=True):
    """The leader ``sender`` to one worker: path changes of its robots, and which of them wait for whom
    (``waiting``: robot -> the robot it waits for, or null) or hold at a wait point (``holding``)."""

    sender: Id
    updates: list[UpdateMsg] = []
    waiting: dict[Id, Id | None] = {}
    holding: list[Id] = []
    v: int = 1


_ENC = msgspec.json.Encoder()
_DEC_LEADER = msgspec.json.Decoder(LeaderMsg)
_DEC_TURNS = msgspec.json.Decoder(TurnsMsg)


def _decode(dec: Any, kind: str, payload: bytes) -> Any:
    if len(payload) > MAX_TRAFFIC_BYTES:
        raise ProtocolError(f"{kind}: {len(payload)} bytes, over the {MAX_TRAFFIC_BYTES} limit", "too_large")
    try:
        msg = dec.decode(payload)
    except (msgspec.ValidationError, msgspec.DecodeError) as exc:
        raise ProtocolError(f"{kind}: {exc}", "invalid") from None
    return msg


def decode_leader(payload: bytes) -> LeaderMsg:
    """A `LeaderMsg`; raises `clients.protocol.ProtocolError` (reason ``too_large`` or ``invalid``)."""
    msg = _decode(_DEC_LEADER, "traffic lead", payload)
    for r in msg.routes:
        _check_route(r)
    return msg


def decode_turns(payload: bytes) -> TurnsMsg:
    """A `TurnsMsg`; raises `clients.protocol.ProtocolError`."""
    msg = _decode(_DEC_TURNS, "traffic turns", payload)
    for u in msg.updates:
        nums = np.concatenate([np.asarray(u.path, float).ravel(), np.asarray(u.plan, float).ravel()])
        if not np.isfinite(nums).all():
            raise ProtocolError(f"traffic turns: robot {u.robot}: a coordinate is not finite", "invalid")
    return msg


def _check_route(r: RouteMsg) -> None:
    if not r.route:
        raise ProtocolError(f"traffic lead: robot {r.robot}: empty route", "invalid")
    nums = np.asarray([*np.asarray(r.route, float).ravel(), r.x, r.y, r.max_speed, r.radius])
    if not np.isfinite(nums).all() or r.max_speed <= 0 or r.radius <= 0:
        raise ProtocolError(f"traffic lead: robot {r.robot}: a number is not finite (or a speed or radius "
                            "not > 0)", "invalid")


def encode(msg: LeaderMsg | TurnsMsg) -> bytes:
    return _ENC.encode(msg)


def leader(workers: Iterable[str], group: str = "") -> str | None:
    """The worker that leads the traffic of ``group`` among ``workers``: the rendezvous owner of
    `LEADER_KEY` (`clients.ownership.owner`), None without workers."""
    return ownership.owner(LEADER_KEY, sorted(workers), group)


def route_msg(robot: str, map_id: str, generation: int, route: np.ndarray, max_speed: float, radius: float,
              pos: Any = None, hold: bool = False) -> RouteMsg:
    """A `RouteMsg` from numpy (``pos``: the robot's [x, y, ...] or None: the route's start)."""
    wp = np.asarray(route, np.float64).reshape(-1, 2)
    p = wp[0] if pos is None else pos
    return RouteMsg(robot, map_id, int(generation), [(float(a), float(b)) for a, b in wp.tolist()],
                    float(max_speed), float(radius), float(p[0]), float(p[1]), bool(hold))


def trim_route(route: np.ndarray, pos: Any) -> np.ndarray:
    """The rest of ``route`` (K, 2) [m] for a robot at ``pos`` (x, y) [m]: ``pos``, its nearest point on the
    route, then the route's waypoints after it (repeated points dropped). A new leader registers robots with
    it, so a robot inside a passage has a route that starts inside (and keeps its turn)."""
    wp = np.asarray(route, np.float64).reshape(-1, 2)
    p = np.asarray(pos, np.float64)[:2]
    if len(wp) < 2:
        return np.vstack([p, wp]) if len(wp) else p[None, :]
    a, e = wp[:-1], np.diff(wp, axis=0)
    ee = np.einsum("ij,ij->i", e, e)
    f = np.clip(np.einsum("ij,ij->i", p - a, e) / np.where(ee > 0, ee, 1.0), 0.0, 1.0)
    q = a + f[:, None] * e
    k = int(np.argmin(np.hypot(*(q - p).T)))
    out = np.vstack([p, q[k], wp[k + 1:]])
    keep = np.ones(len(out), bool)
    keep[1:] = np.hypot(*np.diff(out, axis=0).T) > 1e-6
    return out[keep] if keep.sum() >= 2 else np.vstack([p, wp[-1]])


def rebuild_order(robots: Iterable[str], holding: dict[str, bool],
                  inside: Callable[[str], bool]) -> list[str]:
    """The order in which a new leader registers robots (their request times): robots whose (trimmed) route
    starts inside a passage (``inside(robot)``), then robots that were going, then robots that were holding;
    by id within each.

    >>> rebuild_order(["c", "b", "a", "d"], {"a": True, "d": True}, lambda r: r == "d")
    ['d', 'b', 'c', 'a']
    """
    return sorted(robots, key=lambda rid: (0 if inside(rid) else 1 + bool(holding.get(rid)), rid))


class TrafficShare:
    """The Zenoh side of a worker's part in its group's traffic (see the module).

    Declares two subscribers on the node's session: ``lodestar/traffic/lead/[{group}/]{worker}`` (what
    the workers tell this worker while it leads) and ``lodestar/traffic/turns/[{group}/]{worker}`` (its
    leader's decisions). Callbacks run on Zenoh's threads: they decode and hand the message on
    (``on_lead``, ``on_turns``); a malformed message is dropped, counted (``dropped``) and logged.

    Parameters
    ----------
    session : zenoh.Session
    worker, group : str
        This worker's id and group.
    on_lead, on_turns : callable
        Receive the decoded `LeaderMsg` / `TurnsMsg`.
    warn : callable, optional
        ``warn(kind, text)``: a rate-limited log (the node's).
    """

    def __init__(self, session: Any, worker: str, group: str, *, on_lead: Callable[[LeaderMsg], None],
                 on_turns: Callable[[TurnsMsg], None],
                 warn: Callable[[str, str], None] | None = None) -> None:
        import zenoh

        self.session, self.worker, self.group = session, worker, group
        self._warn = warn or (lambda kind, text: log.warning(text))
        self.dropped = 0
        self.sent = 0
        self._pubs: dict[str, Any] = {}
        self._subs = [
            session.declare_subscriber(traffic_lead_key(worker, group),
                                       self._callback("traffic-lead", decode_leader, on_lead)),
            session.declare_subscriber(traffic_turns_key(worker, group),
                                       self._callback("traffic-turns", decode_turns, on_turns)),
        ]
        self._zenoh = zenoh

    def _callback(self, kind: str, decode: Callable[[bytes], Any], then: Callable[[Any], None]) -> Callable:
        def cb(sample: Any) -> None:
            try:
                msg = decode(sample.payload.to_bytes())
            except ProtocolError as exc:
                self.dropped += 1
                self._warn(kind, f"dropped {kind} message on {sample.key_expr}: {exc}")
                return
            try:
                then(msg)
            except Exception as exc:  # noqa: BLE001 - a Zenoh callback must never raise
                self.dropped += 1
                self._warn(kind, f"handling a {kind} message failed: {exc!r}")
        return cb

    def to_leader(self, leader_id: str, msg: LeaderMsg) -> None:
        self._put(traffic_lead_key(leader_id, self.group), encode(msg))

    def to_worker(self, worker: str, msg: TurnsMsg) -> None:
        self._put(traffic_turns_key(worker, self.group), encode(msg))

    def _put(self, key: str, payload: bytes) -> None:
        try:
            pub = self._pubs.get(key)
            if pub is None:
                # reliable and never dropped on congestion: a lost turn would leave a robot held for good
                pub = self._pubs[key] = self.session.declare_publisher(
                    key, congestion_control=self._zenoh.CongestionControl.BLOCK)
            pub.put(payload)
            self.sent += 1
        except Exception as exc:  # noqa: BLE001 - a closed session while shutting down
            self._warn("traffic-send", f"publishing on {key} failed: {exc}")

    def close(self) -> None:
        for ent in (*self._subs, *self._pubs.values()):
            with contextlib.suppress(Exception):  # already gone with the session
                ent.undeclare()
        self._subs, self._pubs = [], {}
