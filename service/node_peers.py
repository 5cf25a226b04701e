"""The other workers' robots in a worker's tick: what goes out on ``lodestar/peers/{worker}`` and what
comes in, each position brought to the moment it is used.

Each worker publishes its robots once per tick (`service.sharding.encode_peers`) and takes the other workers'
robots near its own into its controller as robots without a path (`service.node_tick`). A row used as it was
received is old: the owner's pose had waited in its inbox up to a tick, the message goes out at the end of the
owner's tick, and the receiver uses it at its *next* tick. Measured in ``lodestar bench failover --routes
cross --trace`` (docs/sharding.md): a worker's view of the other worker's robot was 0.10 s old (up to 0.22 s),
0.10 m (up to 0.15 m) behind it at 1 m/s, while its own robots' poses were at most one tick old: two robots of
different workers closing at 1 m/s each saw each other 0.1 m further than they were, the whole 2 x 0.05 m
footprint margin of the run, and touched.

So both ends age the rows with the one latency rule, `planning.control.latency.predict_poses` (constant
velocity, capped at `planning.control.latency.MAX_HORIZON_S`), each on its own monotonic clock (no clock
sync between machines):

- `own_rows`: the owner advances each pose by its age at the moment of publishing (now - its receive time);
  a row is then the robot's position when the message leaves;
- `others_rows`: the receiver advances each row by the time since the message arrived (the transport hop,
  sub-millisecond on a host, a few ms on a LAN, is not counted), plus ``delay_s``: the horizon its own robots
  get (``command_delay_s`` and the tick's compute, with ``--predict-poses``; 0 without).

Because both ends age the rows, a worker publishes its message at most every `PEERS_PERIOD_S` (0.1 s: every
other tick at 20 Hz), not every tick (`peers_due`): a row a tick older is still advanced to the moment it is
used, and what the constant-velocity rule misses over that extra tick is the robot's acceleration and turn,
``a dt^2 / 2`` and ``v w dt^2 / 2``: 1.3 mm at 1 m/s^2 and 0.9 mm at 1 m/s turning at 0.75 rad/s, for 0.05 s.
Each message costs its sender the rows and the encoding (0.45 ms a tick at 333 robots, measured live) and
every receiver Zenoh's delivery and the decoding; halving them halves what the exchange adds per worker
(docs/sharding.md "A worker's fixed cost"). After a membership change every worker publishes every tick for
`PEERS_EAGER_S`: a worker woken from a hang waits for the survivors' messages before it commands
(`service.node_tick.TickMixin._hold_handback`), and a new traffic leader for positions.

Frames and units: world frame; m, m/s, s (monotonic).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from planning.control.batch import rows_array
from planning.control.latency import MAX_HORIZON_S, predict_poses
from planning.control.spatial_hash import near_rows

__all__ = ["NEAR_HOLD_S", "PEERS_EAGER_S", "PEERS_PERIOD_S", "NearPeers", "aged", "others_rows", "own_rows",
           "peers_due", "waiting_rows"]


#: A worker's ``lodestar/peers/{worker}`` message goes out at most this often [s] (`peers_due`).
PEERS_PERIOD_S = 0.1
#: ... and at every tick for this long after a membership change [s].
PEERS_EAGER_S = 1.0
#: `NearPeers` looks over all the other workers' rows again at least this often [s] (and at every new message
#: or change of this worker's robots), with the margin two robots can close in that time
NEAR_HOLD_S = 0.15
#: ... plus this much for a pose's noise between two of a robot's poses [m]
NEAR_SLACK_M = 0.25


def peers_due(now: float, sent_at: float, tick_s: float, changed_at: float) -> bool:
    """Whether a worker publishes its peers message at the tick starting at ``now`` (monotonic [s]): its last
    one went out at ``sent_at``, ticks are ``tick_s`` [s] apart, the membership last changed at
    ``changed_at``. Every `PEERS_PERIOD_S` (half a tick early counts: tick jitter never skips two), every
    tick within `PEERS_EAGER_S` of a change.

    >>> [peers_due(t, 0.0, 0.05, -9.0) for t in (0.05, 0.0999, 0.1, 0.15)]
    [False, True, True, True]
    >>> peers_due(0.05, 0.0, 0.05, 0.0), peers_due(0.02, 0.0, 0.01, -9.0), peers_due(0.095, 0.0, 0.01, -9.0)
    (True, False, True)
    """
    return now - changed_at < PEERS_EAGER_S or now - sent_at >= PEERS_PERIOD_S - 0.5 * tick_s


def aged(rows: np.ndarray, age_s: np.ndarray | float) -> np.ndarray:
    """Peers rows ``[x, y, vx, vy, radius]`` (N, 5) advanced at their velocity by ``age_s`` [s] (capped)."""
    rows = np.asarray(rows, dtype=np.float64).reshape(-1, 5)
    if not len(rows):
        return rows
    poses = np.column_stack([rows[:, 0:2], np.zeros(len(rows)), rows[:, 2:4]])
    out = rows.copy()
    out[:, 0:2] = predict_poses(poses, age_s, 0.0)[:, 0:2]
    return out


def own_rows(robots: Mapping[str, Any], fresh_after: float, now: float) -> tuple[list[str], np.ndarray]:
    """This worker's robots with a fresh pose (received after ``fresh_after``), each advanced to ``now``.

    ``robots``: id -> entry with ``pose`` ``[x, y, yaw, vx, vy]``, ``pose_rx`` (monotonic receive time [s])
    and ``radius`` [m]. Returns ids and rows ``[x, y, vx, vy, radius]`` for `service.sharding.encode_peers`.
    """
    ids: list[str] = []
    poses: list[Any] = []  # [x, y, yaw, vx, vy] each, packed once below (a batch's rows are array rows)
    rx: list[float] = []
    rad: list[float] = []
    for rid, r in robots.items():
        p = r.pose
        if p is None or r.pose_rx < fresh_after:
            continue
        ids.append(rid)
        poses.append(p)
        rx.append(r.pose_rx)
        rad.append(r.radius)
    if not ids:
        return ids, aged(np.zeros((0, 5)), now - np.asarray(rx, dtype=np.float64))
    p = rows_array(poses, 5)
    arr = np.empty((len(ids), 5))
    arr[:, 0:2], arr[:, 2:4], arr[:, 4] = p[:, 0:2], p[:, 3:5], rad
    return ids, aged(arr, now - np.asarray(rx, dtype=np.float64))


def others_rows(peers: Mapping[str, tuple[list[str], np.ndarray, float]], own: Any, now: float | None = None,
                delay_s: float = 0.0) -> tuple[list[str], np.ndarray]:
    """The other workers' robots (ids, rows ``[x, y, vx, vy, radius]``) but those in ``own``.

    ``peers``: worker -> (ids, rows, monotonic arrival [s]) of its last message. A robot just taken over
    may still be in its old owner's last message (a killed worker's message stays until ``track_ttl_s``):
    ``own`` (ids this worker serves) drops it. With ``now`` the rows are advanced to ``now`` + ``delay_s``
    (see the module), all messages' rows in one `aged` call; without, returned as received (a new array).
    """
    ids: list[str] = []
    arrays = []
    ages = []
    contains = own.__contains__
    for pids, rows, rx in list(peers.values()):
        if any(map(contains, pids)):  # rare (a takeover in flight): the C loop first, the filter only then
            keep = [k for k, i in enumerate(pids) if i not in own]
            rows, pids = rows[keep], [pids[k] for k in keep]
        if not pids:
            continue
        arrays.append(rows)
        ids.extend(pids)
        if now is not None:
            ages.append(np.full(len(pids), max(now - rx, 0.0) + delay_s))
    if not ids:
        return [], np.zeros((0, 5))
    if now is None:
        return ids, np.concatenate(arrays)
    rows = arrays[0] if len(arrays) == 1 else np.concatenate(arrays)  # aged() makes the new array
    return ids, aged(rows, ages[0] if len(ages) == 1 else np.concatenate(ages))


def waiting_rows(robots: Mapping[str, Any], fresh_after: float, states: Any, now: float,
                 horizon_s: float | None = None) -> dict[str, tuple[list[str], np.ndarray]]:
    """This worker's robots that its controller does not step (state in ``states``: a plan pending, a
    failed goal), with a fresh pose, per map id: ids and rows ``[x, y, vx, vy, radius]``.

    Such a robot gets zero commands and stops where it is; it must stay an obstacle for the robots that
    drive, exactly as another worker's robot (a robot without a path in the controller). Without this, a
    robot a worker had just taken over (its plan pending after a kill or a hang) was in no controller at
    all: its old owner was gone, and its new one neither stepped it nor took it from the peers messages
    (it owns it). Traced in ``bench failover --routes cross`` (hang): a robot driven into such a one.
    ``horizon_s``: advance them by their age since receipt plus this [s] (the node's pose prediction);
    None: as received, as the driving robots' poses without prediction.
    """
    out: dict[str, tuple[list[str], list[tuple[float, ...]], list[float]]] = {}
    for rid, r in robots.items():
        p = r.pose
        if p is None or r.state not in states or r.pose_rx < fresh_after:
            continue
        ids, rows, rx = out.setdefault(r.map_id, ([], [], []))
        ids.append(rid)
        rows.append((p[0], p[1], p[3], p[4], r.radius))
        rx.append(r.pose_rx)
    res = {}
    for mid, (ids, rows, rx) in out.items():
        arr = np.asarray(rows, dtype=np.float64).reshape(-1, 5)
        if horizon_s is not None:
            arr = aged(arr, now - np.asarray(rx, dtype=np.float64) + horizon_s)
        res[mid] = (ids, arr)
    return res


class NearPeers:
    """The other workers' robots that may be within ``reach`` of this worker's robots on one map, kept
    between the ticks of one set of peers messages (one per map id).

    A tick needs the peers rows within ``reach`` [m] of its robots, each advanced to the tick (`others_rows`,
    then the pair finder in `service.node_tick`). Aging every row and searching all of them each tick cost
    0.7 ms a tick at 667 peers (live, 3 workers of 1000 robots) though messages come every 0.1 s and few
    peers are near. `rows` looks over a worker's rows only when its message or this worker's robots changed,
    or `NEAR_HOLD_S` passed since that worker's last look, keeping as candidates the rows within ``reach``
    plus what the two can close by the next look: the row's own advance (at most its speed x
    `MAX_HORIZON_S`, the cap of `aged`), this worker's robot's travel at ``vmax`` [m/s] over `NEAR_HOLD_S`
    (and twice the cap with ``predicted`` poses) and `NEAR_SLACK_M`. Only the candidates are aged and
    searched at each tick; the result, in order and values, is what the whole search gives, as long as no
    robot moves faster than that (a robot's pose that jumps further is seen at the next look, at most
    `NEAR_HOLD_S` later).
    """

    def __init__(self) -> None:
        # per map id: the own robots' ids of the last look, and per worker (its message's arrival, when its
        # look expires [monotonic s], the indices of its candidate rows)
        self._cache: dict[str, tuple[frozenset[str], dict[str, tuple[float, float, np.ndarray]]]] = {}

    def rows(self, mid: str, peers: Mapping[str, tuple[list[str], np.ndarray, float]], own: Any,
             now: float, delay_s: float, poses: Mapping[str, Any], reach: float, vmax: float,
             predicted: bool = False, own_xy: Callable[[], np.ndarray] | None = None,
             ) -> tuple[list[str], np.ndarray]:
        """Candidate peers of map ``mid`` (ids, rows ``[x, y, vx, vy, radius]`` advanced as `others_rows`
        with ``now``, ``delay_s``): ``peers`` and ``own`` as `others_rows`, ``poses`` this tick's robots of
        the map (id -> ``[x, y, ...]``, world m), ``reach`` [m] the search's, ``vmax`` [m/s] the fastest
        robot of the map, ``predicted``: ``poses`` are advanced by up to `MAX_HORIZON_S`; ``own_xy``: gives
        the positions of ``poses`` (N, 2) when asked (the tick packs them once for this and its own search).

        Each worker's rows are looked over on their own: at a new message from that worker, after
        `NEAR_HOLD_S` since its last look, or when this worker's robots on the map changed (then all). With
        three workers a message comes about every tick (the others publish at ticks of either parity), and
        only the new one's rows are looked over, not every worker's (docs/sharding.md "A live worker's CPU
        by part"); the candidates are each worker's rows within the margin of its look, as before.
        """
        if not peers or not poses:
            self._cache.pop(mid, None)
            return [], np.zeros((0, 5))
        got = self._cache.get(mid)
        if got is None or got[0] != poses.keys():
            got = (frozenset(poses), {})
            self._cache[mid] = got
        looks = got[1]
        xy = None
        keep = {}
        for w, (ids, rows, rx) in peers.items():
            look = looks.get(w)
            if look is None or look[0] != rx or now > look[1]:
                if xy is None:
                    xy = own_xy() if own_xy is not None else rows_array(poses.values(), 5)[:, :2]
                look = looks[w] = (rx, now + NEAR_HOLD_S, self._look(rows, xy, reach, vmax, predicted))
            k = look[2]
            if len(k):
                keep[w] = (ids if len(k) == len(ids) else [ids[i] for i in k.tolist()],
                           rows if len(k) == len(ids) else rows[k], rx)
        if len(looks) > len(peers):  # a worker gone: its look goes too
            for w in [w for w in looks if w not in peers]:
                del looks[w]
        return others_rows(keep, own, now, delay_s)

    @staticmethod
    def _look(rows: np.ndarray, own_xy: np.ndarray, reach: float, vmax: float, predicted: bool) -> np.ndarray:
        """Indices of the ``rows`` (one worker's message) that may come within ``reach`` [m] of a robot at
        ``own_xy`` (N, 2) before the next look (see the class)."""
        if not len(rows):
            return np.zeros(0, np.int64)
        travel = vmax * (NEAR_HOLD_S + (2.0 * MAX_HORIZON_S if predicted else 0.0)) + NEAR_SLACK_M
        advance = float(np.sqrt((rows[:, 2] ** 2 + rows[:, 3] ** 2).max())) * MAX_HORIZON_S
        # one compiled call: the rows with one of own_xy in range (was the pairs, then np.unique of them)
        return near_rows(rows, own_xy, float(reach + advance + travel))
