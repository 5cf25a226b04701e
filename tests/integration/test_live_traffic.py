"""Fleet coordination over Zenoh: 6 robots swap rooms through a corridor one robot wide, live.

Router (this process), a ``lodestar controller`` process and a ``lodestar fleet`` process on 127.0.0.1 free
ports (as test_live_crowd). Two 3.5 m rooms are joined by a 2.5 m corridor 0.9 m wide (robots of 0.25 m: two
would need 1.1 m); three robots in each room go to the other one. The controller's coordination must make
them take turns: every robot arrives, none touches a wall or another robot (the fleet's ground truth), and
this process hears statuses ``waiting`` naming the robot waited for, and timed plans on
``lodestar/plan/{robot}``.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import zenoh

from clients import protocol as wire
from clients.procs import child_process, controller_command, lodestar_command
from clients.zenoh_config import free_port, make_config

sys.path.insert(0, str(Path(__file__).parent))
from _node_env import wait_for_controller  # noqa: E402

pytestmark = pytest.mark.timeout(150)

RES = 0.05
ROOM, CORR, WIDTH = 3.5, 2.5, 0.9
W_M, H_M = 2 * ROOM + CORR, 3.5


def _rows() -> list[str]:
    W, H = round(W_M / RES), round(H_M / RES)
    lo, hi = H_M / 2 - WIDTH / 2, H_M / 2 + WIDTH / 2
    rows = []
    for j in range(H):
        y = (j + 0.5) * RES
        line = []
        for i in range(W):
            x = (i + 0.5) * RES
            wall = i in (0, 1, W - 2, W - 1) or j in (0, 1, H - 2, H - 1)
            corridor_wall = ROOM <= x < ROOM + CORR and not (lo <= y < hi)
            line.append("@" if wall or corridor_wall else ".")
        rows.append("".join(line))
    return rows


def _robots() -> list[dict]:
    spots = [(0.7, 0.7), (0.7, 2.8), (2.3, 1.75)]
    out = []
    for k, (x, y) in enumerate(spots):
        out.append({"id": f"w{k}", "start": [x, y], "goal": [W_M - x, y], "max_speed": 0.5, "radius": 0.25})
        out.append({"id": f"e{k}", "start": [W_M - x, y], "goal": [x, y], "max_speed": 0.5, "radius": 0.25})
    return out


def test_six_robots_take_turns_in_a_corridor_one_robot_wide(tmp_path):
    map_path = tmp_path / "corridor.json"
    map_path.write_text(json.dumps({"resolution": RES, "origin": [0.0, 0.0], "rows": _rows()}))
    goals = tmp_path / "goals.json"
    robots = _robots()
    goals.write_text(json.dumps({"robots": robots}))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    waits: list[tuple[str, str | None]] = []
    plans: dict[str, wire.TimedPlan] = {}
    lock = threading.Lock()

    def on_status(sample):
        st = wire.Status.decode(bytes(sample.payload.to_bytes()))
        if st.state == "waiting":
            with lock:
                waits.append((str(sample.key_expr).rsplit("/", 1)[-1], st.waiting_for))

    def on_plan(sample):
        p = wire.TimedPlan.decode(bytes(sample.payload.to_bytes()))
        with lock:
            plans[str(sample.key_expr).rsplit("/", 1)[-1]] = p

    with zenoh.open(make_config("router", listen=[endpoint])) as session, \
            child_process(controller_command([endpoint], rate_hz=20, default_map=str(map_path),
                                             data_dir=tmp_path, duration=140)):
        subs = [session.declare_subscriber("lodestar/status/*", on_status),
                session.declare_subscriber("lodestar/plan/*", on_plan)]
        wait_for_controller(session)
        out = subprocess.run(
            lodestar_command("fleet", "--connect", endpoint, "--goals", str(goals), "--map-file",
                             str(map_path), "--duration", "90", "--rate", "40", "--radius", "0.25",
                             "--batched", "--json"),
            capture_output=True, text=True, timeout=120)
        for s in subs:
            s.undeclare()
    assert out.stdout.strip(), out.stderr[-3000:]
    doc = json.loads(out.stdout)
    s = doc["summary"]
    assert len(doc["robots"]) == len(robots)
    assert s["collisions"] == {"wall": 0, "robot": 0, "obstacle": 0}, doc
    for r in doc["robots"]:
        assert r["reached"] and not r["collided"], r
        assert r["min_clearance"] > 0 and r["min_separation"] > 0, r
    ids = {r["id"] for r in robots}
    with lock:
        assert waits, "no robot ever waited: the corridor was not coordinated"
        assert all(w in ids and (f is None or f in ids) for w, f in waits), waits
        assert any(f is not None and f[0] != w[0] for w, f in waits), waits   # a robot of the other room
        assert set(plans) <= ids and len(plans) >= 3
        for p in plans.values():
            ts = [q[2] for q in p.points]
            assert ts == sorted(ts) and len(p.points) >= 2
    assert s["reached"] == len(robots) and out.returncode == 0, out.stderr[-3000:]
