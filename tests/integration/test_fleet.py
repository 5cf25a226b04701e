"""A fleet of simulated robots reaches its goals through a real controller node in another process."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from clients import protocol as P  # noqa: N812
from clients.fleet import FleetTask, run_fleet
from clients.procs import child_process, controller_command, lodestar_command
from clients.sim_robot import SimRobot
from clients.zenoh_config import free_port, make_config
from planning.maps import grid_from_json

sys.path.insert(0, str(Path(__file__).parent))
from _node_env import wait_for_controller  # noqa: E402

pytestmark = pytest.mark.timeout(120)

# A 10 m x 6 m room (0.1 m cells) with a wall in the middle from y = 1 to 4 m.
W, H = 100, 60


def _room_rows() -> list[str]:
    rows = []
    for j in range(H):
        rows.append("".join(
            "@" if i in (0, W - 1) or j in (0, H - 1) or (48 <= i < 52 and 10 <= j < 40) else "."
            for i in range(W)))
    return rows


@pytest.fixture()
def room(tmp_path):
    doc = {"resolution": 0.1, "origin": [0.0, 0.0], "rows": _room_rows()}
    path = tmp_path / "room.json"
    path.write_text(json.dumps(doc))
    return path, grid_from_json(doc)


@pytest.fixture()
def router():
    """The test process hosts the Zenoh router; controller and fleet connect to it as clients."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(make_config("router", listen=[endpoint])) as session:
        yield endpoint, session


def test_fleet_cli_robots_reach_goals_around_a_wall(room, router, tmp_path):
    map_path, _ = room
    endpoint, session = router
    goals = tmp_path / "goals.json"
    goals.write_text(json.dumps({"robots": [
        {"id": "a", "start": [2.0, 3.0], "goal": [8.0, 3.0], "max_speed": 0.8},
        {"id": "b", "start": [8.0, 1.0], "goal": [2.0, 5.0], "max_speed": 0.8},
    ]}))
    with child_process(controller_command([endpoint], rate_hz=20, default_map=str(map_path),
                                          data_dir=tmp_path, duration=100)):
        wait_for_controller(session)
        out = subprocess.run(
            lodestar_command("fleet", "--connect", endpoint, "--goals", str(goals),
                             "--map-file", str(map_path), "--duration", "60", "--json",
                             "--record", str(tmp_path / "fleet.mcap")),
            capture_output=True, text=True, timeout=90)
    assert out.returncode == 0, out.stdout + out.stderr
    doc = json.loads(out.stdout)
    assert [r["id"] for r in doc["robots"]] == ["a", "b"]
    # --record (issue 11): the run's topics as MCAP, with the map and both robots, judged collision-free
    from clients.recording import read_recording, summarize

    rec = summarize(read_recording(tmp_path / "fleet.mcap"))
    assert rec["robots"] == ["a", "b"] and rec["collisions"]["robots_collided"] == []
    assert rec["messages"]["/lodestar/map"] == 1 and rec["messages"]["/lodestar/path/a"] >= 1
    for r in doc["robots"]:
        assert set(r) >= {"id", "reached", "collided", "time_to_goal", "min_separation", "max_cmd_gap_s"}
        assert r["reached"] and not r["collided"]
        assert r["time_to_goal"] > 0
        assert r["final_distance"] < 0.3
    assert doc["robots"][0]["path_length"] > 6.5   # 6 m apart: it went around the wall, not through it
    assert doc["summary"]["reached"] == 2 and doc["summary"]["ok"] is True


def test_batched_fleet_with_a_diff_drive_robot_reaches_goals(room, router, tmp_path):
    map_path, grid = room
    endpoint, _ = router
    tasks = [FleetTask(SimRobot("p1", 2.0, 1.5, max_speed=0.8), (2.0, 4.5)),
             FleetTask(SimRobot("p2", 7.0, 4.5, max_speed=0.8), (7.0, 1.5)),
             FleetTask(SimRobot("p3", 8.7, 1.5, yaw=1.5, kinematics="diff-drive", max_speed=0.6), (8.7, 4.5))]
    with child_process(controller_command([endpoint], rate_hz=20, default_map=str(map_path),
                                          data_dir=tmp_path, duration=100)), \
            zenoh.open(make_config("client", connect=[endpoint])) as session:
        result = run_fleet(session, tasks, grid=grid, map_id=None, duration=60.0, rate_hz=40.0, batched=True,
                           wait_controller_s=30.0)
    doc = result.to_json()
    assert [r["id"] for r in doc["robots"]] == ["p1", "p2", "p3"]
    assert result.ok, doc
    for r in result.robots:
        assert r.min_clearance > 0          # never touched a wall
        # Commands kept coming: after its first command no robot went cmd_timeout (0.5 s) without one, so
        # none ever stopped by itself, allowing for the scheduling delays the run measured (this process's
        # late ticks, and the node's own: its stamps of two commands more than a 20 Hz tick apart); and it
        # heard at least half the node's 20 Hz over its time to goal.
        node_late = max(0.0, r.max_cmd_stamp_gap_s - 1 / 20)
        bound = 0.5 + result.max_tick_lateness_s + node_late
        assert r.max_cmd_gap_after_first_s <= bound, (r, result.summary())
        assert r.commands >= 0.5 * 20 * r.time_to_goal, r
    assert set(result.trajectories) == {"p1", "p2", "p3"}
    assert all(len(result.paths[rid]) >= 2 for rid in ("p1", "p2", "p3"))


def test_collisions_are_judged_on_ground_truth_without_any_controller(room, router):
    """Overlap with a track, another robot or a wall counts, and nothing is 'reached' without a controller."""
    _, grid = room
    endpoint, _ = router
    tasks = [FleetTask(SimRobot("c1", 2.0, 2.0), (3.0, 2.0)),        # a track will sit on it
             FleetTask(SimRobot("c2", 8.0, 2.0), (8.0, 5.0)),        # 0.3 m from c3: discs overlap
             FleetTask(SimRobot("c3", 8.3, 2.0), (8.0, 1.0)),
             FleetTask(SimRobot("c4", 5.35, 2.5), (7.0, 2.5)),       # 0.15 m from the wall at x = 5.2
             FleetTask(SimRobot("c5", 2.0, 5.0), (3.0, 5.0))]        # free and far from everything
    with zenoh.open(make_config("client", connect=[endpoint])) as session:
        pub = session.declare_publisher(P.tracks_key("test"))
        stop = threading.Event()

        def publish_tracks() -> None:
            while not stop.wait(0.05):
                pub.put(P.Tracks(time.time(), (P.Track("t1", 2.1, 2.0, 0.0, 0.0, 0.2),)).encode())

        th = threading.Thread(target=publish_tracks, daemon=True)
        th.start()
        try:
            result = run_fleet(session, tasks, grid=grid, map_id=None, duration=2.0, rate_hz=20.0)
        finally:
            stop.set()
            th.join(2)
            pub.undeclare()
    got = {r.id: r for r in result.robots}
    assert got["c1"].collided and got["c1"].min_separation == pytest.approx(-0.3, abs=1e-6)
    assert got["c2"].collided and got["c3"].collided
    assert got["c2"].min_separation == pytest.approx(-0.1, abs=1e-6)
    assert got["c4"].collided and got["c4"].min_clearance == pytest.approx(-0.05, abs=1e-6)
    assert not got["c5"].collided and got["c5"].min_clearance > 0
    assert not any(r.reached for r in result.robots) and not result.ok
    assert all(r.state == "none" for r in result.robots)   # no controller answered


def test_arrival_needs_the_current_goal_id_and_the_robot_at_its_goal(router):
    """Issue 13 item 10: statuses without the fleet's goal_id, or 'reached' away from the goal, do not count.

    The test process plays the controller: it reads the goal_ids the fleet sends and answers with forged
    statuses. f1 sits on its goal but hears 'reached' without a goal_id and with a goal_id it was never sent;
    f2 hears 'reached' with its own goal_id 3 m from its goal (a re-routed robot); f3 sits on its goal and
    hears 'reached' with its goal_id: only f3 has arrived.
    """
    endpoint, _ = router
    tasks = [FleetTask(SimRobot("f1", 2.0, 2.0), (2.0, 2.0)),
             FleetTask(SimRobot("f2", 2.0, 5.0), (5.0, 5.0)),
             FleetTask(SimRobot("f3", 8.0, 2.0), (8.0, 2.0))]
    goal_ids: dict[str, str] = {}
    with zenoh.open(make_config("client", connect=[endpoint])) as session:
        def on_goal(sample) -> None:
            goal = P.Goal.decode(sample.payload.to_bytes())
            goal_ids[P.robot_from_key(str(sample.key_expr), P.GOAL_PREFIX)] = goal.goal_id
        sub = session.declare_subscriber(P.GOAL_SUB, on_goal)
        pubs = {rid: session.declare_publisher(P.status_key(rid)) for rid in ("f1", "f2", "f3")}
        stop = threading.Event()

        def forge() -> None:
            while not stop.wait(0.1):
                if len(goal_ids) < 3:
                    continue
                pubs["f1"].put(P.Status(time.time(), "reached").encode())
                pubs["f1"].put(P.Status(time.time(), "reached", goal_id="f1-forged").encode())
                pubs["f2"].put(P.Status(time.time(), "reached", goal_id=goal_ids["f2"]).encode())
                pubs["f3"].put(P.Status(time.time(), "reached", goal_id=goal_ids["f3"]).encode())

        th = threading.Thread(target=forge, daemon=True)
        th.start()
        try:
            result = run_fleet(session, tasks, grid=None, map_id=None, duration=3.0, rate_hz=20.0)
        finally:
            stop.set()
            th.join(2)
            sub.undeclare()
            for pub in pubs.values():
                pub.undeclare()
    assert len(goal_ids) == 3, goal_ids
    got = {r.id: r for r in result.robots}
    assert got["f3"].reached and got["f3"].tasks_done == 1
    assert not got["f1"].reached and got["f1"].state == "none"     # no status it sent was about f1's goal
    assert not got["f2"].reached and got["f2"].final_distance == pytest.approx(3.0, abs=0.05)
    assert result.foreign_statuses > 0 and result.rejected_arrivals > 0
    assert not result.ok


def test_a_forged_goal_does_not_make_the_fleet_report_a_robot_reached_elsewhere(room, router, tmp_path):
    """Issue 13 item 10, live: a goal for robot b from outside the fleet re-routes it; the fleet notices the
    foreign goal in b's statuses, re-sends b's own goal, and reports b reached only at its own goal."""
    map_path, grid = room
    endpoint, session = router
    tasks = [FleetTask(SimRobot("a", 2.0, 1.5, max_speed=0.8), (2.0, 4.5)),
             FleetTask(SimRobot("b", 7.0, 4.5, max_speed=0.8), (7.0, 1.5))]
    forged = P.Goal(9.0, 4.5, radius=0.2, max_speed=0.8).encode()   # no goal_id, as in the probe
    heard_navigating = threading.Event()

    def on_status(sample) -> None:
        if P.Status.decode(sample.payload.to_bytes()).state == "navigating":
            heard_navigating.set()

    sub = session.declare_subscriber(P.status_key("b"), on_status)
    forger = session.declare_publisher(P.goal_key("b"))
    stop = threading.Event()
    forged_count = [0]

    def forge() -> None:
        if not heard_navigating.wait(60.0):
            return
        deadline = time.monotonic() + 2.0    # forge for 2 s once b is under way, then stop
        while time.monotonic() < deadline and not stop.wait(0.3):
            forger.put(forged)
            forged_count[0] += 1

    th = threading.Thread(target=forge, daemon=True)
    with child_process(controller_command([endpoint], rate_hz=20, default_map=str(map_path),
                                          data_dir=tmp_path, duration=100)), \
            zenoh.open(make_config("client", connect=[endpoint])) as fleet_session:
        wait_for_controller(session)
        th.start()
        try:
            result = run_fleet(fleet_session, tasks, grid=grid, map_id=None, duration=40.0, rate_hz=40.0)
        finally:
            stop.set()
            th.join(5)
            sub.undeclare()
            forger.undeclare()
    assert forged_count[0] > 0, "the forger never ran"
    got = {r.id: r for r in result.robots}
    for r in result.robots:
        assert r.reached, r
        assert r.final_distance <= 0.3, r                      # reached means at its own goal
    assert result.foreign_statuses > 0, result.summary()   # the fleet saw b working on a goal it never sent
    assert got["b"].path_length > 3.0 - 0.1                    # it went somewhere, then came back to its goal


def test_fleet_cli_lifelong_tasks_need_the_map(tmp_path):
    goals = tmp_path / "goals.json"
    goals.write_text(json.dumps({"robots": [{"id": "a", "start": [2.0, 3.0], "goal": [8.0, 3.0]}]}))
    out = subprocess.run(lodestar_command("fleet", "--goals", str(goals), "--tasks", "lifelong"),
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == [
        "lodestar fleet: INVALID_REQUEST: lifelong tasks need the map: give --map-file, or --server with "
        "--map"]
