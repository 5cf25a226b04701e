"""The live view: what it computes agrees with the controller, and its socket streams real Zenoh traffic.

The socket tests run the app under uvicorn on a free port (a thread of the
test), with a Zenoh router hosted by the test on a free loopback port (multicast
scouting off) that the view joins as a client; messages are published with
`clients.protocol` and read back over a real WebSocket (``websockets``).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import socket
import threading
import time

import httpx
import numpy as np
import pytest
import uvicorn
import websockets
import zenoh

from clients import protocol as P  # noqa: N812
from clients.zenoh_config import free_port, make_config
from planning import apf
from planning.controller import Controller, ControllerParams, Tracks
from service.app import create_app
from service.live_view.hub import connect_endpoints
from service.live_view.state import FleetView, range_outline
from service.settings import Settings

pytestmark = pytest.mark.timeout(90)


# ---------------------------------------------------------------------- the same rules as the controller


def test_range_outline_is_where_the_controllers_repulsion_starts():
    """Just inside the outline a robot's rim is repelled (eq. 3-7), just outside it is not."""
    p = ControllerParams()
    pos, vel, r_obs = np.array([[2.0, 1.0]]), np.array([[0.6, -0.3]]), np.array([0.3])
    outline = range_outline(pos, vel, r_obs, k1=p.k1, b=p.b, elliptic=True, n=72)[0]
    r_robot = 0.2
    for scale, inside in ((0.99, True), (1.01, False)):
        rim = pos[0] + (outline - pos[0]) * scale           # points on the robot's rim
        u = (rim - pos[0]) / np.linalg.norm(rim - pos[0], axis=1)[:, None]
        centre = rim + r_robot * u                          # the robot's centre, rim facing the obstacle
        rel = centre - pos[0]
        rho = np.linalg.norm(rel, axis=1) - r_robot - r_obs[0]
        rho0 = apf.elliptic_rho0(rel, np.repeat(vel, len(rel), axis=0), k1=p.k1, b=p.b)
        mag = apf.repulsion_magnitude(rho, rho0, eta=p.eta, rho_min=p.rho_min)
        assert (mag > 0).all() if inside else (mag == 0).all()
    # stretched along the velocity: farthest ahead, nearest behind
    reach = np.linalg.norm(outline - pos[0], axis=1)
    ahead = np.argmax(outline @ (vel[0] / np.linalg.norm(vel[0])))
    assert reach[ahead] == pytest.approx(reach.max(), rel=0.02) and reach.min() < p.b + r_obs[0] < reach.max()


def test_classic_modes_draw_the_fixed_range_b():
    out = range_outline(np.zeros((1, 2)), np.array([[1.0, 0.0]]), np.array([0.25]), k1=5.0, b=3.0,
                        elliptic=False, n=8)
    assert np.allclose(np.linalg.norm(out[0], axis=1), 3.25)


def test_the_view_advances_anchors_as_the_controller_does():
    """A robot driven by the real controller along a pruned path: the view names the controller's anchor."""
    params = ControllerParams(safety=False)
    ctrl = Controller(params)
    ctrl.set_robot("r1", radius=0.2, max_speed=1.0)
    path = np.array([[0.0, 0.0], [2.0, 0.0], [2.3, 0.2], [2.6, 1.5], [4.0, 1.5]])
    ctrl.set_path("r1", path)
    view = FleetView(params)
    view.path("r1", P.PathMsg(0.0, "m", tuple(map(tuple, path.tolist())), 5.0), 0.0)
    pose = np.zeros(5)
    seen = set()
    for k in range(400):
        out = ctrl.step(k * 0.05, {"r1": pose.copy()}, Tracks.empty(), 0.05)
        view.pose("r1", *pose.tolist(), float(k))              # the pose the controller answered
        frame = view.frame(float(k), 0.0)["robots"]
        v = np.asarray(out.cmd_xy[0], float)
        pose[:2] += v * 0.05
        pose[3:] = v
        assert (frame["ax"][0], frame["ay"][0]) == tuple(path[int(out.anchor_index[0])].round(3)), k
        seen.add(int(out.anchor_index[0]))
        if out.state[0] == "reached":
            break
    assert seen == {1, 2, 3, 4}    # every waypoint after the start, in turn, up to the goal


def test_connect_endpoints_reach_wildcard_listeners_on_loopback():
    assert connect_endpoints(["tcp/0.0.0.0:1", "udp/10.1.2.3:2"], []) == ["tcp/127.0.0.1:1", "udp/10.1.2.3:2"]


# ---------------------------------------------------------------------- the socket, over real Zenoh


class _Uvicorn:
    """The app under uvicorn on a free port, in a thread; stopped (bounded) on exit."""

    def __init__(self, settings: Settings) -> None:
        self.port = free_port()
        self.app = create_app(settings)
        config = uvicorn.Config(self.app, host="127.0.0.1", port=self.port, log_level="warning",
                                lifespan="on", ws="auto")   # as `lodestar serve`
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.url = f"127.0.0.1:{self.port}"

    def __enter__(self) -> _Uvicorn:
        self.thread.start()
        end = time.monotonic() + 30
        while not self.server.started:
            assert time.monotonic() < end and self.thread.is_alive(), "uvicorn did not start"
            time.sleep(0.02)
        return self

    def __exit__(self, *exc) -> None:
        self.server.should_exit = True
        self.thread.join(15)


@pytest.fixture()
def router():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(make_config("router", listen=[endpoint])) as session:
        yield endpoint, session


def _settings(tmp_path, endpoint: str | None, **kw) -> Settings:
    return Settings(data_dir=tmp_path / "data", controller=False, access_log=False, plan_threads=2,
                    zenoh_connect=[endpoint] if endpoint else [], zenoh_listen=[], **kw)


async def _messages(ws, until, timeout: float = 15.0) -> list[dict]:
    """Messages read until ``until(messages)`` holds (bounded)."""
    out: list[dict] = []
    end = time.monotonic() + timeout
    while not until(out):
        left = end - time.monotonic()
        assert left > 0, f"gave up waiting; got {[m['type'] for m in out][-20:]}"
        out.append(json.loads(await asyncio.wait_for(ws.recv(), left)))
    return out


def _frames(msgs):
    return [m for m in msgs if m["type"] == "frame"]


def _publish_while(session, stop: threading.Event, rate_hz: float = 20.0) -> threading.Thread:
    """Publish a robot's pose, command and an obstacle's tracks at ``rate_hz`` until ``stop``."""
    def run() -> None:
        k = 0
        while not stop.is_set():
            x = 1.0 + 0.01 * k
            session.put(P.pose_key("r1"), P.Pose(float(k), x, 2.0, 0.5, 0.2, 0.0).encode())
            session.put(P.cmd_key("r1"), P.Command(float(k), 0.2, 0.0, 0.2, 0.0, k, worker="w0").encode())
            track = P.Track("o1", 5.0, 2.0, -0.5, 0.0, 0.3)
            session.put(P.tracks_key("cam"), P.Tracks(float(k), (track,)).encode())
            session.put(P.pose_key("bad"), b'{"t": 1, "x": NaN}')                # malformed: dropped, counted
            k += 1
            stop.wait(1.0 / rate_hz)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    return th


def test_socket_streams_paths_frames_and_ranges_from_zenoh(tmp_path, router):
    endpoint, session = router
    stop = threading.Event()
    with _Uvicorn(_settings(tmp_path, endpoint)) as srv:
        live = srv.app.state.live
        assert live is not None    # started by the lifespan: it was told of a Zenoh network
        end = time.monotonic() + 20
        while live.feed is None:
            assert time.monotonic() < end, live.error
            time.sleep(0.05)
        # low-rate kinds are subscribed from the start: a path published before any viewer is kept
        path = ((1.0, 2.0), (3.0, 2.0), (6.0, 4.0))
        pub = session.declare_publisher(P.path_key("r1"))
        end = time.monotonic() + 10
        while not pub.matching_status.matching:
            assert time.monotonic() < end
            time.sleep(0.02)
        pub.put(P.PathMsg(time.time(), "map-a", path, 5.6).encode())
        plan = ((1.0, 2.0, time.time() - 1.0), (6.0, 4.0, time.time() + 30.0))
        end = time.monotonic() + 10
        put_at = -1.0
        while not (live.view.robots.get("r1") and live.view.robots["r1"].plan is not None
                   and live.view.robots["r1"].radius == 0.35):
            assert time.monotonic() < end
            if time.monotonic() - put_at >= 0.5:   # again every 0.5 s: a put before the view's subscribers
                put_at = time.monotonic()           # matched reaches nobody (CI timed out once)
                session.put(P.status_key("r1"), P.Status(1.0, "navigating", distance=5.1).encode())
                session.put(P.goal_key("r1"), P.Goal(6.0, 4.0, radius=0.35).encode())
                session.put(P.plan_key("r1"), P.TimedPlan(time.time(), "map-a", plan).encode())
            time.sleep(0.05)

        async def watch():
            async with websockets.connect(f"ws://{srv.url}/live/ws") as ws:
                publisher = _publish_while(session, stop)
                try:
                    msgs = await _messages(ws, lambda m: len([f for f in _frames(m)
                                                               if f["robots"]["w"] == ["w0"]]) >= 25)
                finally:
                    stop.set()
                    publisher.join(5)
                return msgs

        msgs = asyncio.run(watch())
        assert msgs[0]["type"] == "hello" and msgs[0]["mode"] == "elliptic" and msgs[0]["b"] == 3.0
        statics = [m for m in msgs if m["type"] == "statics"]
        assert statics and statics[0]["robots"]["r1"]["path"] == [list(p) for p in path]
        assert statics[0]["robots"]["r1"]["map"] == "map-a"
        assert len(statics[0]["robots"]["r1"]["plan"]) == 2
        assert len(statics) == 1          # sent once per version, not per frame
        frames = _frames(msgs)
        last = frames[-1]
        r = last["robots"]
        assert r["id"] == ["r1"] and r["st"] == ["navigating"] and r["d"] == [5.1] and r["w"] == ["w0"]
        assert r["r"] == [0.35] and r["v"] == [0.2] and r["map"] == ["map-a"]
        assert (r["ax"], r["ay"]) == ([3.0], [2.0])      # the second waypoint, 2 m ahead
        assert r["px"][0] is not None and 1.0 < r["px"][0] < 6.0    # due on its timed plan now
        [track] = last["tracks"]
        assert track[:6] == ["o1", 5.0, 2.0, -0.5, 0.0, 0.3]
        outline = np.array(track[6]).reshape(-1, 2)
        p = ControllerParams()
        expect = range_outline(np.array([[5.0, 2.0]]), np.array([[-0.5, 0.0]]), np.array([0.3]), k1=p.k1,
                               b=p.b, elliptic=True)[0]
        assert np.abs(outline - expect).max() <= 0.006
        # the frames are the server's, in order, at its rate
        seqs = [f["seq"] for f in frames]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
        stats = httpx.get(f"http://{srv.url}/live/stats", timeout=5).json()
        assert stats["dropped"].get("pose/not_finite", 0) >= 1, stats
        assert stats["received"]["cmd"] >= 1 and stats["frames"] >= len(frames)


def test_a_slow_viewer_skips_frames_instead_of_queueing_them(tmp_path, router):
    """A client that stops reading: frames are skipped for it (counted), and it gets the newest after."""
    endpoint, session = router
    with _Uvicorn(_settings(tmp_path, endpoint)) as srv:
        live = srv.app.state.live
        # a big fleet, so that 3 s of frames overflow the sockets' buffers (9 MB: 150 kB a frame)
        n = 2000
        ids = tuple(f"r{k}" for k in range(n))
        poses = np.column_stack([np.linspace(0, 50, n), np.linspace(0, 30, n), np.zeros((n, 3))])
        stop = threading.Event()

        def publish() -> None:
            while not stop.is_set():
                session.put(P.poses_key("fleet"), P.BatchedPoses(time.time(), ids, poses).encode(binary=True))
                stop.wait(0.05)

        th = threading.Thread(target=publish, daemon=True)
        th.start()

        async def watch():
            # a small receive buffer (no autotuning): the kernel cannot hide the slowness behind megabytes
            sock = socket.socket()
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 32 << 10)
            sock.connect(("127.0.0.1", srv.port))
            sock.setblocking(False)
            async with websockets.connect(f"ws://{srv.url}/live/ws", sock=sock, max_size=1 << 24,
                                          max_queue=1, compression=None,   # deflate: 10 x smaller
                                          close_timeout=0.5) as ws:   # megabytes stand before the close
                got = await _messages(ws, lambda m: any(f["robots"]["id"] for f in _frames(m)))
                first = _frames(got)[-1]
                await asyncio.sleep(3.0)                          # reads nothing for 3 s
                newest = live.latest().seq
                msgs = await _messages(ws, lambda m: any(f["seq"] >= newest for f in _frames(m)), 30.0)
                return first["seq"], newest, [f["seq"] for f in _frames(msgs)]

        try:
            start, newest, seqs = asyncio.run(watch())
        finally:
            stop.set()
            th.join(5)
        stats = httpx.get(f"http://{srv.url}/live/stats", timeout=5).json()
        # it caught up with the newest frame having received fewer frames than were built meanwhile
        assert len(seqs) < newest - start and stats["skipped"] > 0, (start, newest, seqs, stats)
        assert np.diff(seqs).min() >= 1                     # in order, never twice
        end = time.monotonic() + 10                          # and the closed socket is forgotten
        while live.viewers:
            assert time.monotonic() < end
            time.sleep(0.05)


def test_socket_needs_the_token_when_the_service_has_one(tmp_path):
    settings = _settings(tmp_path, None, api_token="s3cret")
    with _Uvicorn(settings) as srv:
        assert srv.app.state.live is None       # no Zenoh network named: starts at the first viewer

        async def attempt(query: str):
            async with websockets.connect(f"ws://{srv.url}/live/ws{query}") as ws:
                return json.loads(await asyncio.wait_for(ws.recv(), 10))

        with pytest.raises(websockets.ConnectionClosed) as info:
            asyncio.run(attempt(""))
        assert info.value.rcvd.code == 1008
        assert asyncio.run(attempt("?token=s3cret"))["type"] == "hello"
        assert srv.app.state.live is not None
        end = time.monotonic() + 10                 # it says why it shows nothing
        while srv.app.state.live.error is None:
            assert time.monotonic() < end
            time.sleep(0.05)
        assert "no Zenoh endpoint" in srv.app.state.live.error
        base = f"http://{srv.url}"
        assert httpx.get(base + "/", timeout=5).status_code == 200              # the page holds no data
        assert httpx.get(base + "/live/static/live.js", timeout=5).status_code == 200
        assert httpx.get(base + "/live/stats", timeout=5).status_code == 401
        with contextlib.suppress(Exception):
            srv.app.state.live.close()
