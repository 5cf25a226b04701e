"""The controller node over real Zenoh sessions on loopback (free ports, multicast off).

The node runs in the test process (so its counters can be read) or as a
spawned ``lodestar controller`` process; robots are `_node_robot.TestRobot`
clients in threads or spawned processes. Every session is closed; every wait is
bounded.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import zenoh
from prometheus_client import CollectorRegistry, generate_latest

from clients import protocol as wire
from clients.zenoh_config import free_port, make_config
from planning.maps import grid_to_json
from service.node import ControllerNode, NodeOptions

sys.path.insert(0, str(Path(__file__).parent))
from _node_env import GOAL, START, small_grid, wait_for  # noqa: E402
from _node_robot import TestRobot, run_robot_process  # noqa: E402

pytestmark = pytest.mark.timeout(60)

#: Bounds of the tests that start processes: a spawned interpreter (numpy, numba, zenoh imports) and a
#: controller process (its warm-up) may take this long on a busy machine before the test's clock starts.
SPAWN_S = 60.0




def settings(ep: str, **kw) -> SimpleNamespace:
    base = {"zenoh_listen": [ep], "zenoh_connect": [], "zenoh_config": None, "default_map": "small",
            "rate_hz": 20.0}
    base.update(kw)
    return SimpleNamespace(**base)


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def node(endpoint, request):
    extra = getattr(request, "param", {})  # NodeOptions overrides (indirect parametrisation)
    opts = NodeOptions(rate_hz=20.0, node_id="testnode", **extra)
    n = ControllerNode(settings(endpoint), None, options=opts,
                       grids={"small": small_grid()}, registry=CollectorRegistry())
    n.start()
    try:
        yield n
    finally:
        n.close()


def put_routed(session: zenoh.Session, key: str, payload: bytes, timeout: float = 5.0) -> None:
    """Put once the router has told this fresh session that a subscriber matches ``key``.

    A client session that has not yet received the subscribers' declarations may
    drop a publication for lack of a route (seen once in CI); waiting on the
    matching status, and blocking instead of dropping on congestion, makes the
    delivery of every malformed sample deterministic.
    """
    pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    try:
        assert wait_for(lambda: pub.matching_status.matching, timeout), f"no subscriber matches {key}"
        pub.put(payload)
    finally:
        pub.undeclare()


@pytest.mark.timeout(SPAWN_S + 30 + 60)
@pytest.mark.parametrize("node", [{"predict_poses": True}], indirect=True)
def test_robot_in_its_own_process_reaches_its_goal(node, endpoint, tmp_path):
    ctx = mp.get_context("spawn")
    out, ready = ctx.Queue(), ctx.Event()
    p = ctx.Process(target=run_robot_process, args=(endpoint, "r1", START, GOAL, 30.0, out, ready))
    p.start()
    try:
        assert ready.wait(SPAWN_S), "the robot process did not open its session"
        res = out.get(timeout=30 + 15)  # its own 30 s budget starts once its session is open
    finally:
        p.join(10)
        if p.is_alive():
            p.kill()
    assert res["reached"], res
    assert np.hypot(res["final"][0] - GOAL[0], res["final"][1] - GOAL[1]) < 0.5
    assert res["paths"] >= 1 and res["commands"] > 20
    assert "reached" in res["states"] and "failed" not in res["states"]
    # the robot process has exited by now: after pose_timeout without poses the node calls it stale
    assert node.robot_states().get("r1") in ("reached", "stale")
    assert node.stats.plans.get("OK") == 1
    assert node.stats.dropped_total() == 0
    # latency compensation (on here): every pose the controller stepped on was predicted, by at least the
    # command delay and, on average, by at most it plus the tick time and a pose's wait in the inbox (a
    # period each)
    s, o = node.stats, node.options
    assert s.predictions > 20
    mean_h = s.prediction_sum_s / s.predictions
    assert o.command_delay_s <= mean_h <= o.command_delay_s + 3.0 / o.rate_hz, (mean_h, s.prediction_max_s)


def test_path_goes_around_the_wall_and_tokens_are_declared(node, endpoint):
    robot = TestRobot(endpoint, "r2", START, GOAL).start(20.0, until_reached=False)
    try:
        assert wait_for(lambda: robot.log.paths, 10)
        wp = np.array(robot.log.paths[0].waypoints)
        assert tuple(wp[0]) == START and tuple(wp[-1]) == GOAL
        assert wp[:, 1].max() > 2.5  # over the top of the wall
        with zenoh.open(make_config("client", connect=[endpoint])) as s:
            keys = {str(r.ok.key_expr) for r in s.liveliness().get("lodestar/alive/**", timeout=2.0) if r.ok}
        assert {"lodestar/alive/controller/testnode", "lodestar/alive/robot/r2"} <= keys
    finally:
        robot.stop()
        robot.join(5)


def test_stale_poses_get_zero_commands_and_state_stale(node, endpoint):
    """Judged by the node's transition and each command's seq and state, not by wall-clock margins."""
    robot = TestRobot(endpoint, "r3", START, GOAL).start(40.0, until_reached=False)
    try:
        assert wait_for(lambda: any(not c.is_zero for _, c in robot.log.commands), 10)
        robot.publish_poses = False
        assert wait_for(lambda: node.robot_states().get("r3") == "stale", 10)
        # once the node calls it stale, every later command (by seq) is a zero "stale" one while silent
        assert wait_for(lambda: sum(c.state == "stale" for _, c in list(robot.log.commands)) >= 5, 10)
        silent = sorted((c for _, c in list(robot.log.commands)), key=lambda c: c.seq)
        first = next(k for k, c in enumerate(silent) if c.state == "stale")
        after = silent[first:]
        assert len(after) >= 5
        assert all(c.is_zero and c.state == "stale" for c in after), [(c.seq, c.state) for c in after]
        assert [c.seq for c in after] == sorted({c.seq for c in after})  # no duplicate, no reordering
        assert all(c.state in ("planning", "navigating") for c in silent[:first])
        assert "stale" in robot.log.states
        last_stale = after[-1].seq
        robot.publish_poses = True  # poses come back: it navigates again
        assert wait_for(lambda: node.robot_states().get("r3") == "navigating", 10)
        assert wait_for(lambda: any(c.seq > last_stale and c.state == "navigating" and not c.is_zero
                                    for _, c in list(robot.log.commands)), 10)
    finally:
        robot.stop()
        robot.join(5)


MALFORMED = {
    "pose": [b"{not json", b'{"t": 1, "x": NaN, "y": 0, "yaw": 0, "vx": 0, "vy": 0}',
             b'{"t": 1, "x": 0, "y": 0, "yaw": 0, "vx": 0}',
             b'{"t": true, "x": 0, "y": 0, "yaw": 0, "vx": 0, "vy": 0}',
             b'{"t": 1, "x": "0", "y": 0, "yaw": 0, "vx": 0, "vy": 0}', b"[" * 10 + b"1" + b"]" * 10,
             b'{"t": 1, "x": 1e999, "y": 0, "yaw": 0, "vx": 0, "vy": 0}',
             b" " * (wire.MAX_MESSAGE_BYTES + 1)],
    "poses": [b"{}", b'{"t": 1, "ids": ["a"], "poses": [[0, 0, 0, 0]]}',
              b'{"t": 1, "ids": ["a b"], "poses": [[0, 0, 0, 0, 0]]}', b"LSP1garbage"],
    "tracks": [b'{"t": 1, "tracks": [{"id": "o", "x": Infinity, "y": 0, "vx": 0, "vy": 0, "radius": 1}]}',
               b'{"t": 1, "tracks": {}}', b'{"t": 1}'],
    "goal": [b'{"x": 1}', b'{"x": 1, "y": 2, "colour": "red"}', b'{"x": 1, "y": 2, "map_id": 7}',
             b'{"x": -Infinity, "y": 2}'],
}


@pytest.mark.timeout(120)
def test_malformed_messages_are_dropped_and_counted_while_a_robot_arrives(endpoint):
    reg = CollectorRegistry()
    n = ControllerNode(settings(endpoint), None, options=NodeOptions(rate_hz=20.0),
                       grids={"small": small_grid()}, registry=reg)
    n.start()
    try:
        robot = TestRobot(endpoint, "r4", START, GOAL).start(60.0)
        with zenoh.open(make_config("client", connect=[endpoint])) as s:
            assert wait_for(lambda: robot.log.commands, 10)
            prefixes = {"pose": wire.POSE_PREFIX, "poses": wire.POSES_PREFIX, "tracks": wire.TRACKS_PREFIX,
                        "goal": wire.GOAL_PREFIX}
            for kind, payloads in MALFORMED.items():
                sends = [(f"bad{k}", payload) for k, payload in enumerate(payloads)]
                # one key per payload (the node keeps the newest sample per key); an id too long; not UTF-8
                sends += [("x" * 65, b"{}"), ("utf", b"\xff\xfe")]
                for name, payload in sends:  # each delivered: routed first, blocking on congestion
                    put_routed(s, f"{prefixes[kind]}/{name}", payload)
            expected = {kind: len(p) + 2 for kind, p in MALFORMED.items()}
            assert wait_for(lambda: all(n.stats.dropped_total(k) >= v for k, v in expected.items()), 10), \
                sorted(n.stats.dropped.items())
        log = robot.join(65)
        assert log.reached(), (log.states[-3:], log.positions[-1:])
        for kind, v in expected.items():
            assert n.stats.dropped_total(kind) == v, (kind, n.stats.dropped)
        reasons = {r for (_, r) in n.stats.dropped}
        assert {"bad_json", "not_finite", "missing_field", "wrong_type", "too_large", "bad_key",
                "unknown_field"} <= reasons
        assert n.stats.tick_errors == 0 and n.running
        text = generate_latest(reg).decode()
        assert 'lodestar_controller_dropped_messages_total{kind="pose",reason="too_large"} 1.0' in text
    finally:
        n.close()


def test_unknown_robot_is_ignored(node, endpoint):
    """A ghost (poses, no goal) gets nothing, proven against a known robot on the same session and routes.

    The known robot's commands show that this session's subscriptions are routed
    and that the node has ingested the poses sent so far; the ghost's poses go
    out just before the known one's in each round, so once the known robot has
    its answer to a pose sent after the tenth ghost pose, and one tick more, the
    node has had every chance to answer the ghost.
    """
    heard: list[str] = []
    known: list[wire.Command] = []
    with zenoh.open(make_config("client", connect=[endpoint])) as s:
        subs = [s.declare_subscriber(k, lambda smp: heard.append(str(smp.key_expr)))
                for k in (wire.cmd_key("ghost"), wire.status_key("ghost"), wire.path_key("ghost"))]
        subs.append(s.declare_subscriber(wire.cmd_key("known"), lambda smp: known.append(
            wire.Command.decode(smp.payload.to_bytes()))))
        put_routed(s, wire.goal_key("known"), wire.Goal(*GOAL).encode())
        ghost = s.declare_publisher(wire.pose_key("ghost"))
        mine = s.declare_publisher(wire.pose_key("known"))
        sent: list[float] = []
        end = time.monotonic() + 15
        while time.monotonic() < end:
            ghost.put(wire.Pose(time.time(), 1.0, 1.0, 0.0, 0.0, 0.0).encode())
            t = time.time()
            sent.append(t)
            mine.put(wire.Pose(t, 1.0, 3.0, 0.0, 0.0, 0.0).encode())
            answered = [c for c in list(known)
                        if len(sent) > 10 and c.pose_t is not None and c.pose_t >= sent[10]]
            if answered and any(c.seq > answered[0].seq for c in known):
                break
            time.sleep(0.05)
        for sub in subs:
            sub.undeclare()
    assert answered and any(c.seq > answered[0].seq for c in known), "the known robot was never answered"
    assert node.stats.received["pose"] >= 20
    assert heard == []
    assert "ghost" not in node.robot_states() and "known" in node.robot_states()


@pytest.mark.parametrize(("goal", "code"), [
    (wire.Goal(3.1, 1.0, goal_id="into-the-wall"), "GOAL_OCCUPIED"),
    (wire.Goal(5.0, 1.0, map_id="no-such-map", goal_id="into-the-wall"), "MAP_NOT_FOUND"),
])
def test_unreachable_goal_fails_with_the_planner_code(node, endpoint, goal, code):
    statuses: list[wire.Status] = []
    heard = threading.Event()

    def on_status(smp: zenoh.Sample) -> None:
        statuses.append(wire.Status.decode(smp.payload.to_bytes()))
        heard.set()

    with zenoh.open(make_config("client", connect=[endpoint])) as s:
        sub = s.declare_subscriber(wire.status_key("r5"), on_status)
        put_routed(s, wire.goal_key("r5"), goal.encode())
        pub = s.declare_publisher(wire.pose_key("r5"))
        end = time.monotonic() + 10
        while not heard.is_set() and time.monotonic() < end:  # poses until the outcome is heard
            pub.put(wire.Pose(time.time(), 1.0, 1.0, 0.0, 0.0, 0.0).encode())
            heard.wait(0.05)
        sub.undeclare()
    assert statuses and statuses[0].state == "failed"
    assert statuses[0].code == code and statuses[0].goal_id == "into-the-wall"
    assert node.robot_states()["r5"] == "failed"


def test_batched_poses_get_batched_commands_echoing_pose_time(node, endpoint):
    got: list[wire.BatchedCommands] = []
    ids = ("b1", "b2", "b3")

    def full() -> list[wire.BatchedCommands]:
        return [m for m in list(got) if set(m.ids) == set(ids)]

    with zenoh.open(make_config("client", connect=[endpoint])) as s:
        workers: list[bytes | None] = []  # the worker id rides in the attachment of a batch

        def on_cmds(smp: zenoh.Sample) -> None:
            workers.append(None if smp.attachment is None else smp.attachment.to_bytes())
            got.append(wire.BatchedCommands.decode(smp.payload.to_bytes()))

        sub = s.declare_subscriber(wire.cmds_key("f1"), on_cmds)
        for k, rid in enumerate(ids):
            put_routed(s, wire.goal_key(rid), wire.Goal(5.0, 0.5 + k, radius=0.15).encode())
        pub = s.declare_publisher(wire.poses_key("f1"))
        sent = []
        end = time.monotonic() + 15
        # poses, alternately JSON and binary, until 10 batches with all three robots moving came back
        while time.monotonic() < end and sum(np.abs(m.cmds[:, 0]).min() > 0 for m in full()) < 10:
            t = time.time()
            sent.append(t)
            rows = np.array([[1.0, 0.5 + k, 0.0, 0.0, 0.0] for k in range(3)])
            pub.put(wire.BatchedPoses(t, ids, rows, "batched").encode(binary=len(sent) % 2 == 0))
            time.sleep(0.05)
        sub.undeclare()
    assert sum(np.abs(m.cmds[:, 0]).min() > 0 for m in full()) >= 10, got[:3]
    assert all(float(pt) in sent for m in full() for pt in m.pose_t)
    seqs = [m.seq for m in got]
    assert seqs == sorted(set(seqs))  # one message per tick, in order (a loaded link may drop one)
    assert all(st in ("planning", "navigating") for m in got for st in m.states)
    assert workers and set(workers) == {b"testnode"}


class Output:
    """Lines of a process's stdout, read by a thread (so every wait on them is bounded)."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.lines: list[str] = []
        self._new = threading.Condition()
        self._thread = threading.Thread(target=self._read, args=(proc,), daemon=True)
        self._thread.start()

    def _read(self, proc: subprocess.Popen) -> None:
        for line in proc.stdout:
            with self._new:
                self.lines.append(line)
                self._new.notify_all()

    def wait_for(self, text: str, timeout: float) -> bool:
        with self._new:
            return self._new.wait_for(lambda: any(text in ln for ln in self.lines), timeout)

    def text(self) -> str:
        self._thread.join(5)
        return "".join(self.lines)


@pytest.mark.timeout(2 * SPAWN_S + 120)
def test_restarted_controller_process_resumes_the_robot(tmp_path):
    """Router in the test; ``lodestar controller --connect`` as a process, killed and started again.

    Each step waits for its event: the start line, a moving robot, the first
    controller's token going away (the robot's liveliness subscriber), the new
    token (the robot re-sends its goal), commands from the new node (its seq
    starts again at 1).
    """
    ep = f"tcp/127.0.0.1:{free_port()}"
    map_file = tmp_path / "small.json"
    map_file.write_text(json.dumps(grid_to_json(small_grid())))
    env = dict(os.environ, PYTHONUNBUFFERED="1")

    def start_controller(node_id: str) -> tuple[subprocess.Popen, Output]:
        proc = subprocess.Popen(
            [sys.executable, "-m", "service.cli", "controller", "--connect", ep,
             "--default-map", str(map_file), "--node-id", node_id, "--data-dir", str(tmp_path / "data"),
             "--duration", "300"],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        return proc, Output(proc)

    tokens: list[tuple[str, str]] = []

    def on_token(smp: zenoh.Sample) -> None:
        up = smp.kind == zenoh.SampleKind.PUT
        tokens.append((str(smp.key_expr).rsplit("/", 1)[-1], "up" if up else "down"))

    with zenoh.open(make_config("router", listen=[ep])) as router:
        watch = router.liveliness().declare_subscriber(wire.ALIVE_CONTROLLER_SUB, on_token, history=True)
        first, first_out = start_controller("first")
        robot = None
        try:
            assert first_out.wait_for("lodestar controller first:", SPAWN_S), first_out.lines
            robot = TestRobot(ep, "r6", START, GOAL, max_speed=0.6).start(SPAWN_S + 90)
            assert wait_for(lambda: sum(not c.is_zero for _, c in robot.log.commands) >= 10, 15)
            first.kill()
            first.wait(10)
            assert wait_for(lambda: ("first", "down") in tokens, 10)  # a dead process's token goes at once
            assert not robot.log.reached()
            goals_before = robot.log.goals_sent
            second, second_out = start_controller("second")
            try:
                assert second_out.wait_for("lodestar controller second:", SPAWN_S), second_out.lines
                log = robot.join(90)
                assert log.reached()
                assert log.goals_sent > goals_before  # the goal went again when the new token appeared
                # the numbering restarts exactly once: the first node's commands, then only the new node's
                seqs = [c.seq for _, c in log.commands]
                restarts = [k for k in range(1, len(seqs)) if seqs[k] <= seqs[k - 1]]
                assert len(restarts) == 1, restarts
                assert len(seqs) - restarts[0] >= 10  # the new node drove it to the goal
            finally:
                second.terminate()
                second.wait(15)
                assert second.returncode == 0, second_out.text()
        finally:
            watch.undeclare()
            if robot is not None:
                robot.stop()
                robot.join(5)
            if first.poll() is None:
                first.kill()
                first.wait(5)


def test_close_is_bounded_and_idempotent(endpoint):
    n = ControllerNode(settings(endpoint), None, registry=CollectorRegistry())
    n.start()
    t = time.monotonic()
    n.close()
    n.close()
    assert time.monotonic() - t < 5
    assert not n.running
    assert not any(th.name.startswith("lodestar-node") for th in threading.enumerate())


def test_a_new_goal_replaces_the_current_one(node, endpoint):
    robot = TestRobot(endpoint, "r7", START, GOAL).start(30.0)
    try:
        assert wait_for(lambda: robot.log.paths, 10)
        new_goal = (1.0, 3.5)
        with zenoh.open(make_config("client", connect=[endpoint])) as s:
            put_routed(s, wire.goal_key("r7"), wire.Goal(*new_goal, radius=0.2, max_speed=1.0).encode())
            assert wait_for(lambda: len(robot.log.paths) >= 2, 10)
        log = robot.join(35)
        assert tuple(log.paths[-1].waypoints[-1]) == new_goal
        assert log.reached()
        _, x, y = log.positions[-1]
        assert math.hypot(x - new_goal[0], y - new_goal[1]) < 0.5
        assert node.stats.plans["OK"] == 2
    finally:
        robot.stop()
        robot.join(5)
