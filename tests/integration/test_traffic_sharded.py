"""Turns shared across controller workers: robots of different workers through a corridor one robot wide.

Three ``lodestar controller`` processes share a fleet (rendezvous hashing, docs/sharding.md) on a router in
this process (free loopback port, multicast off, 1 s lease). Two rooms are joined by a corridor 1.0 m wide
(robots of 0.25 m, planned with half a cell of margin as 0.275 m: two would need 1.2 m); a robot in the
west room goes east and two in the east room go west, each owned by another worker, so only one
coordinator that sees all of them can make them take turns (`service.traffic_share`: the group's traffic
leader). The robots (`bench._probe_fleet`) follow only their owner's commands and count contacts against
each other and the walls.

Once a robot of one worker is seen waiting for a robot of another (a status ``waiting`` naming it, heard by
this process), the leader is killed (SIGKILL) with robots in or near the corridor: its robots move to the
survivors, the next owner of the leader key rebuilds the turns from the survivors' syncs, and every robot
must still arrive without contact.
"""

from __future__ import annotations

import json
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from bench._probe_fleet import ProbeFleet
from bench.failover import Child
from clients import ownership
from clients import protocol as wire
from clients.zenoh_config import free_port, make_config
from planning.grid import OccupancyGrid
from planning.maps import grid_to_json
from service.traffic_share import leader

pytestmark = pytest.mark.timeout(180)

RES = 0.05
ROOM, CORR, WIDTH, H = 3.5, 1.5, 1.0, 3.5
W = 2 * ROOM + CORR
WORKERS = ["w0", "w1", "w2"]
RADIUS, SPEED = 0.25, 0.5


def _grid() -> OccupancyGrid:
    w, h = round(W / RES), round(H / RES)
    x = (np.arange(w) + 0.5) * RES
    y = (np.arange(h) + 0.5) * RES
    occ = np.zeros((h, w), bool)
    occ[:2, :] = occ[-2:, :] = occ[:, :2] = occ[:, -2:] = True
    in_corr = (x >= ROOM) & (x < ROOM + CORR)
    off_axis = np.abs(y - H / 2) >= WIDTH / 2
    occ[np.ix_(off_axis, in_corr)] = True
    return OccupancyGrid(occ, resolution=RES)


def _pick_ids() -> dict[str, str]:
    """Robot ids (side -> id): the west robot belongs to the leader, the two east robots to the two other
    workers: every turn crosses workers, and the killed leader has a robot to hand over."""
    lead = leader(WORKERS)
    others = [w for w in WORKERS if w != lead]
    want = {"west0": lead, "east0": others[0], "east1": others[1]}
    out: dict[str, str] = {}
    k = 0
    while len(out) < len(want):
        rid = f"r{k}"
        k += 1
        for side, w in want.items():
            if side not in out and ownership.owner(rid, WORKERS) == w:
                out[side] = rid
                break
    return out


def _closest_to_walls(grid: OccupancyGrid, samples: list, t0: float, ids: list[str]) -> dict[str, tuple]:
    """Per robot: its least wall clearance [m] in ``samples``, when [s after the goals] and where."""
    from planning.controller import static_field

    f = static_field(grid)
    out: dict[str, tuple] = {}
    for t, pos in samples:
        c = f.distance_at(pos) - 0.5 * f.resolution - RADIUS
        for k, rid in enumerate(ids):
            if rid not in out or c[k] < out[rid][0]:
                out[rid] = (round(float(c[k]), 3), round(t - t0, 1), np.round(pos[k], 2).tolist())
    return out


class _Worker(Child):
    """A ``lodestar -v controller`` process (`bench.failover.Child`): INFO logs show the leader's rebuilds."""

    def __init__(self, endpoint: str, wid: str, map_file: Path, data_dir: Path) -> None:
        self.id = wid
        super().__init__([sys.executable, "-m", "service.cli", "-v", "controller", "--connect", endpoint,
                          "--id", wid, "--default-map", str(map_file), "--data-dir", str(data_dir), "--rate",
                          "20", "--lease", "1", "--duration", "600"], f"lodestar controller {wid}:")


def test_robots_of_different_workers_take_turns_and_survive_the_leaders_death(tmp_path):
    grid = _grid()
    map_file = tmp_path / "corridor.json"
    map_file.write_text(json.dumps(grid_to_json(grid)))
    ids = _pick_ids()
    ys = (0.7, H - 0.7)  # the rooms' corners; the wait points lie along the walls beside the mouths
    x0, x1 = 1.5, W - 1.5
    routes = [(ids["west0"], (x0, ys[0]), (x1, ys[0])),
              (ids["east0"], (x1, ys[0]), (x0, ys[0])), (ids["east1"], (x1, ys[1]), (x0, ys[1]))]
    owner = {rid: ownership.owner(rid, WORKERS) for rid, _, _ in routes}
    lead = leader(WORKERS)
    ep = f"tcp/127.0.0.1:{free_port()}"
    waits: list[tuple[float, str, str | None]] = []
    cv = threading.Condition()

    trace: list[tuple[float, str, str, str | None]] = []

    def on_status(sample: zenoh.Sample) -> None:
        st = wire.Status.decode(sample.payload.to_bytes())
        trace.append((time.monotonic(), str(sample.key_expr).rsplit("/", 1)[-1], st.state, st.waiting_for))
        if st.state == "waiting":
            with cv:
                waits.append((time.monotonic(), str(sample.key_expr).rsplit("/", 1)[-1], st.waiting_for))
                cv.notify_all()

    def crossed() -> bool:  # a robot waits for a robot of another worker: the turns are shared
        return any(f is not None and owner.get(f) not in (None, owner.get(w)) for _, w, f in waits)

    killed: dict[str, float] = {}
    samples: list[tuple[float, np.ndarray]] = []  # the fleet's positions every 0.1 s
    workers: list[_Worker] = []
    t_start = time.monotonic()
    try:
        with zenoh.open(make_config("router", listen=[ep], extra={"transport/link/tx/lease": 1000})) as s:
            sub = s.declare_subscriber(wire.STATUS_SUB, on_status)
            workers = [_Worker(ep, w, map_file, tmp_path / "data") for w in WORKERS]
            for w in workers:
                assert w.wait_started(90), w.text()[-2000:]
            by_id = {w.id: w for w in workers}
            stop = threading.Event()

            def in_corridor() -> list[int]:
                x = fleet.pos[:, 0].copy()  # the fleet thread's array (replaced whole each step)
                return np.flatnonzero((x > ROOM + 0.3) & (x < ROOM + CORR - 0.3)).tolist()

            def killer() -> None:  # kill the leader once turns crossed workers and a robot is in the corridor
                end = time.monotonic() + 100
                while not stop.is_set() and time.monotonic() < end:
                    with cv:
                        ready = crossed()
                    samples.append((time.monotonic(), fleet.pos.copy()))
                    if ready and in_corridor() and "at" not in killed:
                        killed["at"] = time.monotonic()
                        killed["inside"] = [routes[k][0] for k in in_corridor()]
                        by_id[lead].signal(signal.SIGKILL)
                    stop.wait(0.1)

            # half a cell of margin in the goals: the planner inflates centre to centre (see ProbeFleet)
            fleet = ProbeFleet(ep, routes, grid=grid, rate_hz=20, radius=RADIUS, max_speed=SPEED,
                               margin=RES / 2)
            th = threading.Thread(target=killer, daemon=True)
            th.start()
            res = fleet.run(90.0, workers=len(WORKERS))
            stop.set()
            with cv:
                cv.notify_all()
            th.join(5)
            sub.undeclare()
    finally:
        codes = {w.id: w.stop() for w in workers}
    wall = time.monotonic() - t_start
    summary = res.summary()
    texts = {w.id: w.text() for w in workers}
    changes, last = [], {}
    for e in trace:  # each robot's state changes as this process heard them, for the failure message
        if e[1] != "pos" and last.get(e[1]) != e[2:]:
            last[e[1]] = e[2:]
            changes.append((round(e[0] - fleet.t0, 1), e[1], str(e[2]), e[3]))
    detail = "\n".join([
        f"summary {summary}", f"killed {killed} (fleet t0 {fleet.t0})",
        f"least wall clearance {_closest_to_walls(grid, samples, fleet.t0, [r[0] for r in routes])}",
        f"final positions {np.round(fleet.pos, 2).tolist()}", "state changes heard:",
        *(f"  {c}" for c in changes), *(f"--- {k}\n{v[-2500:]}" for k, v in texts.items())])
    print(detail)  # shown with the failure (pytest truncates long assertion messages)
    assert crossed(), detail
    assert "at" in killed and codes[lead] == -9, (killed, codes)
    assert res.robot_collisions == 0 and res.wall_collisions == 0, detail
    assert res.arrived == len(routes), detail
    assert (np.hypot(*(fleet.pos - fleet.goals).T) < 0.3).all(), (fleet.pos.tolist(), detail)  # and are there
    # the leader's robot, not there yet, was taken over; the next leader rebuilt the turns from the syncs
    lead_robot = res.robots[ids["west0"]]
    if not lead_robot.reached_at < killed["at"]:
        assert lead_robot.workers[0] == lead and len(lead_robot.workers) == 2, (lead_robot.workers, detail)
    nxt = leader([w for w in WORKERS if w != lead])
    assert f"traffic: worker {nxt} rebuilt the turns" in texts[nxt], texts[nxt][-3000:]
    print(f"wall {wall:.1f} s, fleet {res.duration_s:.1f} s, kill at {killed['at'] - fleet.t0:.1f} s after "
          f"the goals with {killed['inside']} in the corridor")
