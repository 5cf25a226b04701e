"""Live recording from Zenoh topics and Foxglove's live WebSocket server (issue 11).

Real Zenoh sessions on loopback (a router on a free port, clients, multicast off), a real
WebSocket client speaking ``foxglove.websocket.v1``; every wait is bounded.
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
import zenoh
from _waits import wait_for  # tests/_waits.py (tests/ on sys.path under pytest)
from websockets.sync.client import connect

from clients import protocol as wire
from clients.recording import Recorder, read_recording, summarize
from clients.recording.channels import pose_message
from clients.recording.live import ZenohRecorder
from clients.zenoh_config import free_port, make_config
from planning.grid import OccupancyGrid

pytestmark = pytest.mark.timeout(60)


def test_zenoh_topics_become_channels_with_their_messages(tmp_path):
    ep = f"tcp/127.0.0.1:{free_port()}"
    grid = OccupancyGrid(np.zeros((8, 12), bool), resolution=0.5)
    out = tmp_path / "live.mcap"
    with zenoh.open(make_config("router", listen=[ep])) as router, \
            zenoh.open(make_config("client", connect=[ep])) as pub_s:
        rec = Recorder(out)
        zr = ZenohRecorder(router, rec, grid=grid, scene_hz=20.0).start()
        try:
            pub = pub_s.declare_publisher(wire.pose_key("r1"))
            assert wait_for(lambda: pub.matching_status.matching, 10.0)
            for k in range(10):
                pub.put(wire.encode_pose(float(k), 1.0 + 0.1 * k, 2.0, 0.0, 1.0, 0.0))
                time.sleep(0.02)
            rows = np.array([[3.0, 1.0, 0.0, 0, 0], [4.0, 1.0, 0, 0, 0]])
            batch = wire.BatchedPoses(0.5, ("f1", "f2"), rows)
            pub_s.put(wire.poses_key("fleet"), batch.encode(binary=True))
            pub_s.put(wire.cmd_key("r1"), wire.encode_command(1.0, 0.5, 0.0, 0.5, 0.0, 7, state="navigating"))
            pub_s.put(wire.status_key("r1"), wire.Status(1.0, "navigating", distance=3.0).encode())
            pub_s.put(wire.path_key("r1"), wire.PathMsg(1.0, "m", ((1.0, 2.0), (5.0, 2.0)), 4.0).encode())
            pub_s.put(wire.tracks_key("cam"), wire.Tracks(1.0, (wire.Track("o1", 4.0, 3.0, -0.5, 0.0, 0.3),))
                      .encode())
            pub_s.put(wire.goal_key("r1"), b"{not json")           # dropped and counted, recording goes on
            pub_s.put(wire.status_key("r1"), wire.Status(2.0, "reached").encode())
            assert wait_for(lambda: rec.counts.get("/lodestar/status/r1", 0) == 2, 10.0), rec.counts
            assert wait_for(lambda: zr.bad == 1, 5.0)
            assert wait_for(lambda: rec.counts.get("/lodestar/robots", 0) >= 2, 5.0)
        finally:
            zr.close()
            rec.close()
    r = read_recording(out)
    assert len(r.messages["/lodestar/pose/r1"]) == 10
    assert [m["pose"]["position"]["x"] for _, m in r.messages["/lodestar/pose/r1"]] == pytest.approx(
        [1.0 + 0.1 * k for k in range(10)])
    assert r.messages["/lodestar/pose/f2"][0][1]["pose"]["position"]["x"] == 4.0   # a batch row
    cmd = r.messages["/lodestar/cmd/r1"][0][1]
    assert (cmd["vx"], cmd["seq"], cmd["state"]) == (0.5, 7, "navigating")
    assert [m["state"] for _, m in r.messages["/lodestar/status/r1"]] == ["navigating", "reached"]
    assert len(r.messages["/lodestar/path/r1"][0][1]["poses"]) == 2
    ent = r.messages["/lodestar/tracks/cam"][0][1]["entities"][0]
    assert ent["id"] == "o1" and ent["cylinders"][0]["size"]["x"] == pytest.approx(0.6)
    assert r.schemas["/lodestar/map"] == "foxglove.Grid" and "/lodestar/goal/r1" not in r.messages
    s = summarize(r)
    assert set(s["robots"]) == {"r1", "f1", "f2"} and s["collisions"] is not None
    # log times are wall clock (ns)
    assert abs(r.start_ns / 1e9 - time.time()) < 120


def test_foxglove_live_server_advertises_the_channels_to_a_websocket_client():
    rec = Recorder(None, foxglove_port=0)
    try:
        assert rec.port and rec.port > 0
        rec.log("pose", "/lodestar/pose/r1", pose_message(1.0, 1.0, 2.0, 0.0), time.time_ns())
        # foxglove-sdk 0.30 speaks "foxglove.sdk.v1", the successor of "foxglove.websocket.v1" (same
        # operations); it refuses a client offering only the old name, so offer both, as Foxglove does
        offered = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
        with connect(f"ws://127.0.0.1:{rec.port}", subprotocols=offered,
                     open_timeout=10) as ws:
            assert ws.subprotocol == "foxglove.sdk.v1"
            info = json.loads(ws.recv(timeout=10))
            assert info["op"] == "serverInfo" and info["name"] == "lodestar"
            seen: dict[str, dict] = {}
            end = time.monotonic() + 10.0
            while "/lodestar/pose/r1" not in seen and time.monotonic() < end:
                msg = ws.recv(timeout=max(0.1, end - time.monotonic()))
                if isinstance(msg, str):
                    obj = json.loads(msg)
                    if obj.get("op") == "advertise":
                        seen.update({c["topic"]: c for c in obj["channels"]})
            assert "/lodestar/pose/r1" in seen, seen
            ch = seen["/lodestar/pose/r1"]
            assert ch["schemaName"] == "foxglove.PoseInFrame" and ch["encoding"] == "json"
            # a channel created while connected is advertised too
            rec.log("status", "/lodestar/status/r1", {"t": 1.0, "state": "navigating"}, time.time_ns())
            end = time.monotonic() + 10.0
            while "/lodestar/status/r1" not in seen and time.monotonic() < end:
                msg = ws.recv(timeout=max(0.1, end - time.monotonic()))
                if isinstance(msg, str) and (obj := json.loads(msg)).get("op") == "advertise":
                    seen.update({c["topic"]: c for c in obj["channels"]})
            assert seen["/lodestar/status/r1"]["schemaName"] == "lodestar.Status"
    finally:
        rec.close()


def test_zenoh_topics_reach_a_foxglove_client_live():
    """`live_recording(foxglove=0)`, what ``--foxglove`` starts: a pose put on Zenoh arrives at a WebSocket
    client as an advertised channel and a binary messageData frame."""
    from clients.recording.live import live_recording

    ep = f"tcp/127.0.0.1:{free_port()}"
    lines: list[str] = []
    with zenoh.open(make_config("router", listen=[ep])) as router, \
            zenoh.open(make_config("client", connect=[ep])) as pub_s, \
            live_recording(router, foxglove=0, say=lines.append) as zr:
        port = zr.rec.port
        assert any(f"ws://127.0.0.1:{port}" in line for line in lines)
        pub = pub_s.declare_publisher(wire.pose_key("r9"))
        assert wait_for(lambda: pub.matching_status.matching, 10.0)
        pub.put(wire.encode_pose(1.0, 2.0, 3.0, 0.0, 0.0, 0.0))
        assert wait_for(lambda: zr.rec.counts.get("/lodestar/pose/r9", 0) == 1, 10.0)
        with connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"],
                     open_timeout=10) as ws:
            chan = None
            end = time.monotonic() + 10.0
            while chan is None and time.monotonic() < end:
                msg = ws.recv(timeout=max(0.1, end - time.monotonic()))
                if isinstance(msg, str) and (obj := json.loads(msg)).get("op") == "advertise":
                    chan = next((c for c in obj["channels"] if c["topic"] == "/lodestar/pose/r9"), None)
            assert chan is not None and chan["schemaName"] == "foxglove.PoseInFrame"
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": chan["id"]}]}))
            # the server takes the subscription on its own thread: a pose put before that reaches no client
            # (CI, once: nothing in 10 s), so the same pose is put again every 0.5 s until one arrives
            data = None
            end = time.monotonic() + 10.0
            while data is None and time.monotonic() < end:
                pub.put(wire.encode_pose(2.0, 2.5, 3.0, 0.0, 0.0, 0.0))
                try:
                    msg = ws.recv(timeout=min(0.5, max(0.1, end - time.monotonic())))
                except TimeoutError:
                    continue
                if isinstance(msg, bytes) and msg[0] == 1:          # messageData: op 1, sub id, time, payload
                    data = json.loads(msg[1 + 4 + 8:])
            assert data is not None and data["pose"]["position"]["x"] == 2.5
        pub.undeclare()
