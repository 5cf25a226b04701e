"""Per-tick traces of the robots that touched in a fleet run: what each worker believed, and what it sent.

`WireRecorder` listens (one Zenoh client session) to every worker's ``lodestar/peers/{worker}`` message and
every ``lodestar/cmd/{robot}`` command, stamping arrivals on the fleet's monotonic clock. With the fleet's
ground truth per step (`bench._probe_fleet.ProbeFleet` with ``trace=True``) `pair_traces` rebuilds, for each
robot-robot contact, the last second before it step by step:

- the truth: both positions, the gap between the discs [m], the velocities [m/s];
- for each robot, its last followed command (worker, ``(vx, vy)``, age [s]);
- for each robot on another worker than its partner: what the partner's worker last heard about it through
  ``lodestar/peers`` (``peer_age_s``: how old that position was at this step, judged against the truth, and
  ``peer_err_m``: how far it was from where the robot really was).

So a contact of two robots on different workers shows whether their controllers saw each other late (a large
``peer_err_m``), never (no peers row), or saw each other in time and still drove into each other.
"""

from __future__ import annotations

import threading
import time
from bisect import bisect_right
from typing import Any

import numpy as np
import zenoh

from clients import protocol as wire
from clients.zenoh_config import make_config
from service.sharding import PEERS_PREFIX, PEERS_SUB, decode_peers

__all__ = ["WireRecorder", "pair_traces", "summary", "wall_traces"]


class WireRecorder:
    """Every peers message and command on the wire, with its arrival (monotonic s); a context manager."""

    def __init__(self, endpoint: str, lease_s: float = 1.0) -> None:
        self.endpoint, self.lease_s = endpoint, lease_s
        self.peers: list[tuple[float, str, float, list[str], np.ndarray]] = []  # (rx, worker, t, ids, rows)
        self.cmds: dict[str, list[tuple[float, str | None, float, float]]] = {}  # robot -> (rx, w, vx, vy)
        self._lock = threading.Lock()
        self._session: Any = None

    def __enter__(self) -> WireRecorder:
        conf = make_config("client", connect=[self.endpoint],
                           extra={"transport/link/tx/lease": int(1000 * self.lease_s)})
        self._session = s = zenoh.open(conf)
        s.declare_subscriber(PEERS_SUB, self._on_peers)
        s.declare_subscriber(wire.CMD_SUB, self._on_cmd)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._session is not None:
            self._session.close()
            self._session = None

    def _on_peers(self, sample: zenoh.Sample) -> None:
        rx = time.monotonic()
        try:
            t, ids, rows = decode_peers(sample.payload.to_bytes())
        except wire.ProtocolError:
            return
        worker = str(sample.key_expr)[len(PEERS_PREFIX) + 1:]
        with self._lock:
            self.peers.append((rx, worker, t, ids, rows))

    def _on_cmd(self, sample: zenoh.Sample) -> None:
        rx = time.monotonic()
        try:
            rid = wire.robot_from_key(str(sample.key_expr), wire.CMD_PREFIX)
            c = wire.Command.decode(sample.payload.to_bytes())
        except wire.ProtocolError:
            return
        with self._lock:
            self.cmds.setdefault(rid, []).append((rx, c.worker, c.vx, c.vy))


def _contacts(events: list[tuple[float, str]]) -> list[tuple[float, str, str]]:
    out = []
    for t, what in events:
        if what.startswith("contact:"):
            a, b = what[len("contact:"):].split("-")
            out.append((t, a.split("(")[0], b.split("(")[0]))
    return out


def pair_traces(fleet: Any, rec: WireRecorder, *, before_s: float = 1.0,
                every: int = 1) -> list[dict[str, Any]]:
    """One trace per robot-robot contact of ``fleet`` (a `ProbeFleet` run with ``trace=True``).

    Each trace: ``t`` (fleet clock [s]), ``pair``, ``workers`` (each robot's worker at the contact) and
    ``rows``, one per fleet step of the ``before_s`` seconds up to the contact (every ``every``-th), with
    ``dt`` (s before the contact), ``gap_m`` (between the discs), and per robot ``pos``, ``vel``, ``cmd``
    (worker, vx, vy, age [s] of the last command heard from that worker) and, when the partner is on
    another worker, ``peer_age_s`` / ``peer_err_m`` (see the module; None: the partner's worker had no
    peers row of it).
    """
    tr = fleet.trace or []
    if not tr:
        return []
    times = np.array([row[0] for row in tr])
    pos_hist = np.stack([row[1] for row in tr])  # (T, N, 2)
    out = []
    for tc, a, b in _contacts(fleet.events):
        ia, ib = fleet.index[a], fleet.index[b]
        k1 = int(np.searchsorted(times, tc, side="right"))
        k0 = int(np.searchsorted(times, tc - before_s))
        wk = {r: fleet.records[r].current for r in (a, b)}
        rows = []
        for k in range(k0, k1, every):
            t = times[k]
            pa, pb = pos_hist[k, ia], pos_hist[k, ib]
            row: dict[str, Any] = {"dt": round(float(t - tc), 3),
                                   "gap_m": round(float(np.hypot(*(pa - pb)) - 2 * fleet.radius), 3)}
            for me, other, im in ((a, b, ia), (b, a, ib)):
                d: dict[str, Any] = {"pos": np.round(pos_hist[k, im], 3).tolist(),
                                     "vel": np.round(tr[k][2][im], 2).tolist()}
                cmds = rec.cmds.get(me, [])
                j = bisect_right([c[0] for c in cmds], t) - 1
                d["cmd"] = None if j < 0 else (cmds[j][1], round(cmds[j][2], 2), round(cmds[j][3], 2),
                                               round(float(t - cmds[j][0]), 3))
                # what my partner's worker last heard about me through my worker's peers message
                wo, wm = wk[other], wk[me]
                if wo is not None and wm is not None and wo != wm:
                    d["peer_age_s"], d["peer_err_m"] = _peer_view(rec, wm, me, t, times, pos_hist[:, im])
                row[me] = d
            rows.append(row)
        out.append({"t": round(float(tc - fleet.t0), 3), "pair": (a, b), "workers": wk, "rows": rows})
    return out


def _peer_view(rec: WireRecorder, worker: str, rid: str, t: float, times: np.ndarray,
               hist: np.ndarray) -> tuple[float | None, float | None]:
    """Age [s] and error [m] at ``t`` of the position of ``rid`` in ``worker``'s latest peers message."""
    for rx, w, _t, ids, rows in reversed(rec.peers):
        if rx > t or w != worker:
            continue
        try:
            j = ids.index(rid)
        except ValueError:
            return None, None
        p = rows[j, :2]
        k = int(np.searchsorted(times, t, side="right")) - 1
        err = float(np.hypot(*(hist[k] - p)))
        # the step whose true position the message held (the closest among the 0.5 s before its arrival)
        lo = int(np.searchsorted(times, rx - 0.5))
        hi = int(np.searchsorted(times, rx, side="right"))
        if hi <= lo:
            return None, round(err, 3)
        kk = lo + int(np.argmin(np.hypot(*(hist[lo:hi] - p).T)))
        return round(float(t - times[kk]), 3), round(err, 3)
    return None, None


def summary(traces: list[dict[str, Any]]) -> dict[str, Any]:
    """Per contact: same or different workers, and the partner's view of each robot at the last step."""
    out = []
    for tr in traces:
        last = tr["rows"][-1] if tr["rows"] else {}
        a, b = tr["pair"]
        out.append({"t": tr["t"], "pair": f"{a}-{b}", "workers": tr["workers"],
                    "views": {r: (last.get(r, {}).get("peer_age_s"), last.get(r, {}).get("peer_err_m"))
                              for r in (a, b)},
                    "cmd_age": {r: (last.get(r, {}).get("cmd") or (None,) * 4)[3] for r in (a, b)}})
    return {"contacts": len(traces), "different_workers": sum(
        len(set(t["workers"].values())) > 1 for t in traces), "each": out}

def _r(x: float) -> float | None:
    return round(float(x), 3) if np.isfinite(x) else None


def wall_traces(fleet: Any, *, before_s: float = 1.0) -> list[dict[str, Any]]:
    """One trace per wall contact: the robot's steps in the ``before_s`` s before it (``dt``, position,
    velocity, the command it applied and that command's age [s]: how long it had been coasting on it; with the
    horizon rule, ``pose_age_s``: how old the pose it answered was when it arrived, ``hold_left_s``: how long
    it was still to be held unchanged, negative once the robot brakes on its own)."""
    tr = fleet.trace or []
    if not tr:
        return []
    times = np.array([row[0] for row in tr])
    out = []
    for tc, what in fleet.events:
        if not what.startswith("wall:"):
            continue
        rid = what[len("wall:"):].split("(")[0]
        i = fleet.index[rid]
        k1 = int(np.searchsorted(times, tc, side="right"))
        k0 = int(np.searchsorted(times, tc - before_s))
        rows = [{"dt": round(float(times[k] - tc), 3), "pos": np.round(tr[k][1][i], 3).tolist(),
                 "vel": np.round(tr[k][2][i], 2).tolist(), "cmd_age_s": round(float(tr[k][4][i]), 3),
                 **({"pose_age_s": _r(tr[k][5][i]), "hold_left_s": _r(tr[k][6][i])}
                    if len(tr[k]) > 6 else {})}
                for k in range(k0, k1)]
        out.append({"t": round(float(tc - fleet.t0), 3), "robot": rid, "worker": fleet.records[rid].current,
                    "max_cmd_age_s": max((r["cmd_age_s"] for r in rows), default=None), "rows": rows})
    return out
