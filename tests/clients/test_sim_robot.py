"""Simulated robots: kinematics from the latest command, the cmd_timeout stop, poses on the wire."""

from __future__ import annotations

import multiprocessing as mp
import threading
import time

import numpy as np
import pytest
import zenoh
from _waits import wait_for  # tests/_waits.py (tests/ on sys.path under pytest)

from clients import protocol as P  # noqa: N812
from clients.command_filter import CommandFilter, parse_alive_key
from clients.ownership import owner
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


@pytest.mark.timeout(120)
def test_spawned_robot_publishes_poses_and_stops_when_commands_stop():
    """Judged by the robot's own pose stream (its stamps, its velocities), not by wall-clock margins."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    ctx = mp.get_context("spawn")
    results = ctx.Queue()
    ready = ctx.Event()
    stop = ctx.Event()
    poses: list[P.Pose] = []
    lock = threading.Lock()
    cmd_timeout = 0.3

    def on_pose(sample: zenoh.Sample) -> None:
        with lock:
            poses.append(P.Pose.decode(sample.payload.to_bytes()))

    def heard() -> list[P.Pose]:
        with lock:
            return list(poses)

    with zenoh.open(make_config("router", listen=[endpoint])) as session:
        sub = session.declare_subscriber(P.pose_key("r1"), on_pose)
        pub = session.declare_publisher(P.cmd_key("r1"), congestion_control=zenoh.CongestionControl.BLOCK)
        proc = ctx.Process(target=run_fleet_process, kwargs=dict(
            conf_json={"mode": "client", "connect": [endpoint]},
            robots=[{"id": "r1", "x": 1.0, "y": 2.0, "max_speed": 1.0}],
            duration=90.0, rate_hz=50.0, cmd_timeout=cmd_timeout, result_queue=results, ready=ready,
            stop=stop))
        proc.start()
        try:
            assert ready.wait(60), "robot process did not open its session"
            assert wait_for(lambda: pub.matching_status.matching, 10), "the robot's subscriber never matched"
            assert wait_for(heard, 10), "no pose heard from the robot"
            # command it for 1 s at 20 Hz
            seq = 0
            t_end = time.monotonic() + 1.0
            while time.monotonic() < t_end:
                seq += 1
                last_sent = time.time()  # the command leaves after this instant (the robot's wall clock too)
                pub.put(P.Command(last_sent, 0.5, 0.0, 0.0, 0.0, seq).encode())
                time.sleep(0.05)
            # no zero command is ever sent: a stop is the robot's own; wait for it and 10 poses after it
            assert wait_for(lambda: sum(p.vx == 0.0 for p in heard() if p.t > last_sent) >= 10, 20)
            got = sorted(heard(), key=lambda p: p.t)
            assert [p.t for p in got] == sorted({p.t for p in got})
            moving = [p for p in got if p.vx > 0.4]
            assert moving, "the robot never moved at the commanded speed"
            # the stop after the last command (a sender held up longer than cmd_timeout on a busy machine
            # makes the robot stop and go again before: that is the same rule, judged below at the end)
            first_stop = next(k for k, p in enumerate(got) if p.t > moving[-1].t and p.vx == 0.0)
            stopped = got[first_stop:]
            # every pose after the stop: still, in one place (no command came any more)
            assert all(p.vx == 0.0 and p.vy == 0.0 for p in stopped)
            assert len({(p.x, p.y) for p in stopped}) == 1, "the robot kept moving without commands"
            # it stopped by its timeout, never before: the last command arrived after it was sent, and the
            # robot drove on for more than cmd_timeout after its arrival
            assert got[first_stop].t - last_sent > cmd_timeout - 0.005
            assert stopped[-1].x - 1.0 >= 0.5 * cmd_timeout  # it did travel before stopping
        finally:
            stop.set()
            try:
                result = results.get(timeout=30)
            finally:
                proc.join(10)
                if proc.is_alive():
                    proc.kill()
                    proc.join(5)
            sub.undeclare()
            pub.undeclare()
    assert result["ids"] == ["r1"]
    # the fleet keeps the newest command per key between its ticks: at most every command, at least one
    assert 1 <= result["cmd_count"][0] <= seq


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

    def declare_subscriber(self, key: str, callback, **_kw) -> _FakePublisher:
        return _FakePublisher(key, [])

    def liveliness(self) -> _FakeSession:
        return self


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


# -- following only the owner -------------------------------------------------------------------------


def _two_workers(robot: str = "r1") -> tuple[CommandFilter, str, str]:
    f = CommandFilter([robot])
    f.worker_joined("w1")
    f.worker_joined("w2")
    own = owner(robot, ["w1", "w2"])
    return f, own, ({"w1", "w2"} - {own}).pop()


def test_filter_follows_the_owner_in_order_and_nothing_else():
    f, own, other = _two_workers()
    assert f.accept("r1", own, seq=1, t=100.0, now=0.0)
    assert not f.accept("r1", other, seq=5, t=100.0, now=0.01)       # alive, not the owner
    assert not f.accept("r1", "w9", seq=5, t=100.0, now=0.02)        # no such worker alive (forged)
    assert not f.accept("r1", own, seq=1, t=100.0, now=0.03)         # a replay
    assert not f.accept("r1", own, seq=0, t=99.0, now=0.04)          # older than the last followed
    assert f.accept("r1", own, seq=2, t=100.05, now=0.05)
    assert f.accept("r1", own, seq=1, t=100.10, now=0.10)            # count restarted, later stamp
    assert not f.accept("r1", None, seq=9, t=200.0, now=0.1)         # unnamed after a named one: forged
    assert not f.accept("r9", own, seq=1, t=100.0, now=0.1)          # not our robot
    assert f.rejected == {"not_live": 1, "not_owner": 1, "stale": 2, "unnamed": 1}
    old = CommandFilter(["r2"])                                       # an older controller: no worker ids
    assert old.accept("r2", None, seq=1, t=1.0, now=0.0) and old.accept("r2", None, seq=2, t=1.1, now=0.1)
    assert f.commanded_by("r1") == [own]


def test_filter_hands_over_when_the_owner_leaves_and_forgets_its_numbers():
    f, own, other = _two_workers()
    assert f.accept("r1", own, seq=10, t=100.0, now=0.0)
    f.worker_left(own)
    assert f.owner("r1") == other
    assert not f.accept("r1", own, seq=11, t=100.05, now=0.05)      # gone: ignored
    assert f.accept("r1", other, seq=1, t=100.05, now=0.05)
    f.worker_joined(own)                                             # back, restarted: numbers from 1
    assert f.owner("r1") == own
    assert f.accept("r1", own, seq=1, t=100.0, now=0.1)
    assert f.commanded_by("r1") == [own, other]


def test_filter_measures_two_workers_commanding_in_consecutive_ticks():
    f, a, b = _two_workers()
    t = 0.0
    for _ in range(5):                       # a alone
        f.accept("r1", a, seq=1, t=t, now=t)
        t += 0.05
    for _ in range(5):                       # clean handover to b
        f.accept("r1", b, seq=1, t=t, now=t)
        t += 0.05
    assert f.dual_command("r1") == (0, 0.0)
    f.accept("r1", a, seq=1, t=t, now=t)     # one stray tick of a
    t += 0.05
    for _ in range(3):
        f.accept("r1", b, seq=1, t=t, now=t)
        t += 0.05
    n, dur = f.dual_command("r1")
    assert n == 2 and dur == pytest.approx(0.05)
    for _ in range(6):                       # a fight: both every tick
        f.accept("r1", a, seq=1, t=t, now=t)
        f.accept("r1", b, seq=1, t=t, now=t + 0.01)
        t += 0.05
    n, dur = f.dual_command("r1")
    assert n == 12 and dur == pytest.approx(5 * 0.05 + 0.01)


def test_alive_keys_with_and_without_a_group():
    assert parse_alive_key("lodestar/alive/controller/w1") == ("", "w1")
    assert parse_alive_key("lodestar/alive/controller/g1/w1") == ("g1", "w1")
    assert parse_alive_key("lodestar/alive/controller/") is None
    assert parse_alive_key("lodestar/alive/controller/a/b/c") is None
    assert parse_alive_key("lodestar/alive/robot/r1") is None


def test_fleet_over_zenoh_follows_only_its_owners_commands():
    """Two live workers, a forger and a replay on loopback: the robot moves only as its owner says."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"

    with zenoh.open(make_config("router", listen=[endpoint])) as ctrl, \
            zenoh.open(make_config("client", connect=[endpoint])) as rob:
        tokens = {w: ctrl.liveliness().declare_token(P.alive_controller_key(w)) for w in ("w1", "w2")}
        with SimFleet(rob, [SimRobot("r1", 0.0, 0.0, max_speed=1.0)], rate_hz=50.0) as fleet:
            assert wait_for(lambda: fleet.filter.workers == {"w1", "w2"}, 10), fleet.filter.workers
            own = fleet.filter.owner("r1")
            other = ({"w1", "w2"} - {own}).pop()
            pub = ctrl.declare_publisher(P.cmd_key("r1"), congestion_control=zenoh.CongestionControl.BLOCK)
            assert wait_for(lambda: pub.matching_status.matching, 10)

            def send(worker, seq, vx, t=None):
                pub.put(P.Command(time.time() if t is None else t, vx, 0.0, 0.0, 0.0, seq, worker=worker)
                        .encode())

            def settle(pred) -> bool:
                return wait_for(lambda: (fleet.step(), pred())[1], 5)

            send(own, 1, 0.3)
            assert settle(lambda: fleet.commands[0, 0] == 0.3)
            t_old = time.time() - 10.0
            send(other, 99, -0.9)          # a live worker that does not own r1 (a stale owner)
            send("forger", 99, -0.9)        # nobody's token
            send(own, 1, -0.9, t=t_old)     # a replay of an old command
            send(None, 99, -0.9)            # no worker named (a forger leaving it out)
            send(own, 2, 0.4)
            assert settle(lambda: fleet.commands[0, 0] == 0.4)
            assert fleet.filter.rejected == {"not_live": 1, "not_owner": 1, "stale": 1, "unnamed": 1}
            # the owner's token vanishes: the other worker takes over, the old one is ignored
            tokens.pop(own).undeclare()
            assert wait_for(lambda: fleet.filter.workers == {other}, 10)
            send(own, 3, -0.9)
            send(other, 1, 0.2)
            assert settle(lambda: fleet.commands[0, 0] == 0.2)
            assert fleet.filter.commanded_by("r1") == [own, other]
            assert fleet.cmd_count[0] == 3
            for tok in tokens.values():
                tok.undeclare()
            pub.undeclare()


def test_fleet_json_reports_first_command_gaps_workers_and_two_worker_stretches():
    """`lodestar fleet --json`'s robot-side figures, against two scripted workers on loopback."""
    from clients.fleet import FleetTask, run_fleet

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    goal_at: list[float] = []
    with zenoh.open(make_config("router", listen=[endpoint])) as ctrl, \
            zenoh.open(make_config("client", connect=[endpoint])) as rob:
        tokens = [ctrl.liveliness().declare_token(P.alive_controller_key(w)) for w in ("w1", "w2")]
        own = owner("r1", ["w1", "w2"])
        other = ({"w1", "w2"} - {own}).pop()
        pub = ctrl.declare_publisher(P.cmd_key("r1"), congestion_control=zenoh.CongestionControl.BLOCK)
        ctrl.declare_subscriber(P.goal_key("r1"), lambda s: goal_at.append(time.monotonic()))
        stop = threading.Event()

        def workers() -> None:
            # after the goal: 0.3 s of planning, then the owner at 20 Hz; in the middle, 3 ticks of the
            # other worker in between (a fight), then a 0.4 s hole in the owner's commands
            while not goal_at and not stop.is_set():
                time.sleep(0.005)
            time.sleep(0.3)
            seq = {own: 0, other: 0}
            k = -1
            while not stop.is_set():   # until the run ends (no gap at its end)
                k += 1
                if not 20 <= k < 28:
                    seq[own] += 1
                    pub.put(P.Command(time.time(), 0.01, 0.0, 0.0, 0.0, seq[own], worker=own).encode())
                if 10 <= k < 13:
                    seq[other] += 1
                    pub.put(P.Command(time.time(), -0.5, 0.0, 0.0, 0.0, seq[other], worker=other).encode())
                time.sleep(0.05)

        th = threading.Thread(target=workers, daemon=True)
        th.start()
        try:
            result = run_fleet(rob, [FleetTask(SimRobot("r1", 1.0, 1.0), (5.0, 1.0))], grid=None, map_id=None,
                               duration=3.0, rate_hz=50.0, goal_delay_s=0.0)
        finally:
            stop.set()
            th.join(5)
            for tok in tokens:
                tok.undeclare()
            pub.undeclare()
    doc = result.to_json()
    r = doc["robots"][0]
    assert r["workers"] == [own]                               # the other worker's commands not followed
    assert doc["summary"]["ignored_commands"]["not_owner"] == 3
    assert 0.25 < r["first_command_s"] < 1.0                   # the scripted planning time, late at most
    assert 0.4 <= r["max_cmd_gap_s"] < 1.2                     # the hole of 8 ticks, not the planning time
    assert r["max_dual_commands"] >= 5 and r["max_dual_command_s"] > 0.05   # 3 ticks of two workers
    assert doc["summary"]["max_dual_commands"] == r["max_dual_commands"]


def test_batched_fleet_follows_the_worker_named_in_the_attachment():
    endpoint = f"tcp/127.0.0.1:{free_port()}"

    robots = [SimRobot("b1", 0.0, 0.0, max_speed=1.0), SimRobot("b2", 1.0, 0.0, max_speed=1.0)]
    with zenoh.open(make_config("router", listen=[endpoint])) as ctrl, \
            zenoh.open(make_config("client", connect=[endpoint])) as rob:
        tokens = [ctrl.liveliness().declare_token(P.alive_controller_key(w)) for w in ("w1", "w2")]
        with SimFleet(rob, robots, rate_hz=50.0, fleet="f1", batched_replies=True) as fleet:
            assert wait_for(lambda: fleet.filter.workers == {"w1", "w2"}, 10)
            pub = ctrl.declare_publisher(P.cmds_key("f1"), congestion_control=zenoh.CongestionControl.BLOCK)
            assert wait_for(lambda: pub.matching_status.matching, 10)

            def send(worker: str | None, seq: int, vx: float) -> None:
                rows = np.array([[vx, 0, 0, 0], [vx, 0, 0, 0]])
                msg = P.BatchedCommands(time.time(), seq, ("b1", "b2"), rows, np.array([time.time()] * 2),
                                        ("navigating", "navigating"))
                pub.put(msg.encode(), attachment=None if worker is None else worker.encode())

            for seq, worker in enumerate(("w1", "w2"), start=1):
                send(worker, seq, 0.1 * seq)
            assert wait_for(lambda: (fleet.step(), fleet.cmd_count.sum() >= 2)[1], 5)
            # each robot followed its own owner's row only
            for n, rid in enumerate(("b1", "b2")):
                assert fleet.commands[n, 0] == pytest.approx(0.1 if owner(rid, ["w1", "w2"]) == "w1" else 0.2)
                assert fleet.filter.commanded_by(rid) == [owner(rid, ["w1", "w2"])]
            send("not/an id", 9, 5.0)                   # a malformed worker id: dropped and counted
            assert wait_for(lambda: (fleet.step(), fleet.dropped == 1)[1], 5)
            for tok in tokens:
                tok.undeclare()
            pub.undeclare()
