"""Simulated robots: kinematics from the latest command, the cmd_timeout stop, poses on the wire."""

from __future__ import annotations

import multiprocessing as mp
import threading
import time

import numpy as np
import pytest
import zenoh

from clients import protocol as P  # noqa: N812
from clients.sim_robot import SimFleet, SimRobot, run_fleet_process
from clients.zenoh_config import free_port, make_config


def _fleet(**kw) -> SimFleet:
    robots = kw.pop("robots", [SimRobot("r1", 0.0, 0.0, max_speed=1.0)])
    return SimFleet(None, robots, rate_hz=20.0, cmd_timeout=0.5, **kw)


def test_holonomic_robot_follows_its_latest_command():
    f = _fleet()
    f.step(now=0.0)
    f.apply_command("r1", vx=0.5, vy=-0.25, v=0.0, w=0.0, now=0.0)
    for k in range(1, 5):
        f.step(now=0.1 * k)
    np.testing.assert_allclose(f.positions[0], [0.2, -0.1], atol=1e-12)
    np.testing.assert_allclose(f.velocities[0], [0.5, -0.25])


def test_robot_stops_by_itself_after_cmd_timeout():
    f = _fleet()
    f.step(now=0.0)
    f.apply_command("r1", vx=0.4, vy=0.0, v=0.0, w=0.0, now=0.0)
    f.step(now=0.2)
    f.step(now=0.4)                     # within the timeout: moves
    x_moving = float(f.positions[0, 0])
    assert x_moving == pytest.approx(0.16)
    f.step(now=0.6)                     # 0.6 s after the command: stopped
    f.step(now=1.0)
    assert f.velocities.tolist() == [[0.0, 0.0]]
    assert float(f.positions[0, 0]) == pytest.approx(x_moving)


def test_speed_limit_scales_commands_down():
    f = _fleet(robots=[SimRobot("r1", 0.0, 0.0, max_speed=0.3)])
    f.step(now=0.0)
    f.apply_command("r1", vx=3.0, vy=4.0, v=0.0, w=0.0, now=0.0)
    f.step(now=0.1)
    assert float(np.hypot(*f.velocities[0])) == pytest.approx(0.3)


def test_diff_drive_robot_uses_v_and_w():
    f = _fleet(robots=[SimRobot("d1", 0.0, 0.0, yaw=np.pi / 2, kinematics="diff-drive", max_speed=1.0)])
    f.step(now=0.0)
    f.apply_command("d1", vx=9.0, vy=9.0, v=0.5, w=0.0, now=0.0)   # vx, vy ignored
    f.step(now=0.2)
    np.testing.assert_allclose(f.positions[0], [0.0, 0.1], atol=1e-12)
    f.apply_command("d1", vx=0.0, vy=0.0, v=0.0, w=1.0, now=0.2)
    f.step(now=0.4)
    assert float(f.yaw[0]) == pytest.approx(np.pi / 2 + 0.2)
    np.testing.assert_allclose(f.positions[0], [0.0, 0.1], atol=1e-12)


def test_bad_robot_descriptions_are_refused():
    with pytest.raises(ValueError, match="kinematics"):
        SimRobot("r1", 0, 0, kinematics="tank")
    with pytest.raises(P.ProtocolError, match="robot id"):
        SimRobot("bad/id", 0, 0)
    with pytest.raises(ValueError, match="unique"):
        SimFleet(None, [SimRobot("a", 0, 0), SimRobot("a", 1, 1)])


def test_command_gap_counts_only_while_the_robot_has_a_goal():
    f = _fleet()
    f._note_command(0, 1.0)              # no goal yet: not counted
    f.set_active("r1", True, now=2.0)
    f._note_command(0, 2.3)
    f._note_command(0, 2.4)
    f.set_active("r1", False, now=3.4)
    assert f.current_gap("r1", now=10.0) == pytest.approx(1.0)


# --------------------------------------------------------------------------- across processes


@pytest.mark.timeout(60)
def test_spawned_robot_publishes_poses_and_stops_when_commands_stop():
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    ctx = mp.get_context("spawn")
    results = ctx.Queue()
    ready = ctx.Event()
    stop = ctx.Event()
    poses: list[tuple[float, P.Pose]] = []
    lock = threading.Lock()

    def on_pose(sample: zenoh.Sample) -> None:
        with lock:
            poses.append((time.monotonic(), P.Pose.decode(sample.payload.to_bytes())))

    with zenoh.open(make_config("router", listen=[endpoint])) as session:
        sub = session.declare_subscriber(P.pose_key("r1"), on_pose)
        pub = session.declare_publisher(P.cmd_key("r1"))
        proc = ctx.Process(target=run_fleet_process, kwargs=dict(
            conf_json={"mode": "client", "connect": [endpoint]},
            robots=[{"id": "r1", "x": 1.0, "y": 2.0, "max_speed": 1.0}],
            duration=30.0, rate_hz=50.0, cmd_timeout=0.3, result_queue=results, ready=ready, stop=stop))
        proc.start()
        try:
            assert ready.wait(20), "robot process did not open its session"
            deadline = time.monotonic() + 10
            while not poses and time.monotonic() < deadline:
                time.sleep(0.05)
            assert poses, "no pose heard from the robot"
            # command it for 1 s at 20 Hz
            seq = 0
            t_end = time.monotonic() + 1.0
            while time.monotonic() < t_end:
                seq += 1
                pub.put(P.Command(time.time(), 0.5, 0.0, 0.0, 0.0, seq).encode())
                time.sleep(0.05)
            t_last_cmd = time.monotonic()
            time.sleep(1.0)   # > cmd_timeout: it must have stopped by itself
            with lock:
                moving = [p for t, p in poses if t < t_last_cmd and p.vx > 0.4]
                late = [p for t, p in poses if t > t_last_cmd + 0.6]
            assert moving, "the robot never moved at the commanded speed"
            assert late, "no pose after the commands stopped"
            assert all(p.vx == 0.0 and p.vy == 0.0 for p in late)
            assert len({(p.x, p.y) for p in late}) == 1, "the robot kept moving without commands"
            assert late[-1].x > 1.3      # it did travel ~0.5 m before stopping
        finally:
            stop.set()
            try:
                result = results.get(timeout=15)
            finally:
                proc.join(10)
                if proc.is_alive():
                    proc.kill()
                    proc.join(5)
            sub.undeclare()
            pub.undeclare()
    assert result["ids"] == ["r1"]
    assert result["cmd_count"][0] >= 10


class _FakePublisher:
    def __init__(self, key: str, sent: list) -> None:
        self.key, self.sent = key, sent

    def put(self, payload: bytes) -> None:
        self.sent.append((self.key, payload))

    def undeclare(self) -> None:
        pass


class _FakeSession:
    """Records what a fleet publishes; subscribers are inert (commands come from apply_command)."""

    def __init__(self) -> None:
        self.sent: list[tuple[str, bytes]] = []

    def declare_publisher(self, key: str) -> _FakePublisher:
        return _FakePublisher(key, self.sent)

    def declare_subscriber(self, key: str, callback) -> _FakePublisher:
        return _FakePublisher(key, [])


def test_pose_noise_changes_what_is_published_not_the_true_state():
    session = _FakeSession()
    with SimFleet(session, [SimRobot("r1", 1.0, 2.0)], pose_noise=0.05, seed=3) as f:
        for k in range(50):
            f.step(now=0.02 * k, wall=100.0 + 0.02 * k)
    poses = [P.Pose.decode(p) for key, p in session.sent if key == P.pose_key("r1")]
    assert len(poses) == 50
    xs = np.array([p.x for p in poses])
    assert 0.01 < xs.std() < 0.1 and abs(xs.mean() - 1.0) < 0.05
    np.testing.assert_array_equal(f.positions, [[1.0, 2.0]])


def test_latency_delays_poses_and_keeps_their_measurement_time():
    session = _FakeSession()
    with SimFleet(session, [SimRobot("r1", 0.0, 0.0)], latency_s=0.1) as f:
        f.step(now=0.0, wall=50.0)
        f.step(now=0.05, wall=50.05)
        assert session.sent == []                       # nothing is due yet
        f.step(now=0.1, wall=50.1)
    stamps = [P.Pose.decode(p).t for _, p in session.sent]
    assert stamps == [50.0]


def test_batched_fleet_sends_one_message_per_tick():
    session = _FakeSession()
    robots = [SimRobot(f"b{k}", float(k), 0.0) for k in range(3)]
    with SimFleet(session, robots, fleet="f1", batched_replies=True) as f:
        f.step(now=0.0, wall=7.0)
    assert [key for key, _ in session.sent] == [P.poses_key("f1")]
    msg = P.BatchedPoses.decode(session.sent[0][1])
    assert msg.ids == ("b0", "b1", "b2") and msg.reply == "batched" and msg.t == 7.0
    np.testing.assert_array_equal(msg.poses[:, 0], [0.0, 1.0, 2.0])
