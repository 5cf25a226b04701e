"""Issue 11: the live view in a real browser while a small fleet drives.

`lodestar serve` runs as its own process (embedded Zenoh router, controller
node, live view); four simulated robots drive through its controller from a
thread of this test; headless Chromium opens ``/`` and is driven over the
DevTools protocol (its WebSocket, with the ``websockets`` client). The test
checks that the robot table lists every robot, that states change over time,
that two screenshots taken a second apart differ where robots moved and not on
a patch of wall far from them, and that the page received frames at the rate
the server built them.
"""

from __future__ import annotations

import base64
import contextlib
import io
import itertools
import json
import os
import shutil
import subprocess
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
import zenoh
from _waits import wait_for  # tests/_waits.py (tests/ on sys.path under pytest)
from PIL import Image

from clients.fleet import FleetTask, run_fleet
from clients.procs import lodestar_command, stop_child
from clients.sim_robot import SimRobot
from clients.zenoh_config import free_port, make_config
from planning.maps import grid_from_json

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = [pytest.mark.timeout(150), pytest.mark.skipif(
    CHROMIUM is None, reason="no chromium (.ci/run installs Debian's 'chromium')")]

# A 10 m x 6 m room (0.1 m cells), a wall in the middle from y = 1 to 4 m (as tests/integration/test_fleet).
W, H = 100, 60
ROOM = {"resolution": 0.1, "origin": [0.0, 0.0], "rows": [
    "".join("@" if i in (0, W - 1) or j in (0, H - 1) or (48 <= i < 52 and 10 <= j < 40) else "."
            for i in range(W))
    for j in range(H)]}
#: id, start, goal [m]: 3-6 m trips, each robot on its own side of the room
ROBOTS = [("r1", (1.5, 1.5), (4.0, 4.5)), ("r2", (8.5, 1.5), (6.0, 4.5)),
          ("r3", (1.5, 5.0), (4.0, 2.0)), ("r4", (8.5, 5.0), (6.5, 2.0))]
VIEWPORT = (1200, 800)


class DevTools:
    """A page of a headless Chromium driven over the DevTools protocol (one WebSocket, one page)."""

    def __init__(self, profile: Path) -> None:
        from websockets.sync.client import connect

        profile.mkdir(parents=True, exist_ok=True)
        self.log = profile.parent / "chromium.log"
        with open(self.log, "w") as log:  # a file, not a pipe nobody reads: Chromium never blocks on it
            self.proc = subprocess.Popen(
                [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                 "--disable-extensions", "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--disable-dev-shm-usage", f"--window-size={VIEWPORT[0]},{VIEWPORT[1]}",
                 "--remote-debugging-port=0", "--remote-allow-origins=*", f"--user-data-dir={profile}",
                 "about:blank"],
                stdout=subprocess.DEVNULL, stderr=log)
        port = self._port(profile, timeout=30.0)
        end = time.monotonic() + 15.0
        while True:
            pages = [t for t in httpx.get(f"http://127.0.0.1:{port}/json/list", timeout=5).json()
                     if t["type"] == "page"]
            if pages or time.monotonic() > end:
                break
            time.sleep(0.1)
        assert pages, "chromium opened no page"
        self._stack = contextlib.ExitStack()
        self.ws = self._stack.enter_context(
            connect(pages[0]["webSocketDebuggerUrl"], max_size=64 << 20, open_timeout=10))
        self._ids = itertools.count(1)
        self.call("Emulation.setDeviceMetricsOverride", width=VIEWPORT[0], height=VIEWPORT[1],
                  deviceScaleFactor=1, mobile=False)

    def _port(self, profile: Path, timeout: float) -> int:
        """The DevTools port, from the file Chromium writes into its profile (bounded wait)."""
        end = time.monotonic() + timeout
        f = profile / "DevToolsActivePort"
        while time.monotonic() < end:
            if self.proc.poll() is not None:
                raise AssertionError(f"chromium exited: {self.log.read_text(errors='replace')[-2000:]}")
            with contextlib.suppress(OSError, ValueError, IndexError):
                return int(f.read_text().splitlines()[0])
            time.sleep(0.05)
        raise AssertionError("chromium did not open its DevTools port")

    def call(self, method: str, **params):
        n = next(self._ids)
        self.ws.send(json.dumps({"id": n, "method": method, "params": params}))
        while True:  # events come in between; skip them
            msg = json.loads(self.ws.recv(timeout=30))
            if msg.get("id") == n:
                assert "error" not in msg, (method, msg["error"])
                return msg["result"]

    def js(self, expr: str):
        r = self.call("Runtime.evaluate", expression=expr, returnByValue=True, awaitPromise=True)
        assert "exceptionDetails" not in r, r["exceptionDetails"]
        return r["result"].get("value")

    def screenshot(self) -> np.ndarray:
        png = base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])
        return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int16)

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._stack.close()
        stop_child(self.proc)


@pytest.fixture()
def service(tmp_path):
    http_port, zport = free_port(), free_port()
    ep = f"tcp/127.0.0.1:{zport}"
    env = {k: v for k, v in os.environ.items() if not k.startswith("LODESTAR_")}
    proc = subprocess.Popen(lodestar_command("serve", "--port", str(http_port), "--data-dir",
                                             str(tmp_path / "data"), "--listen", ep, "--no-access-log"),
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    base = f"http://127.0.0.1:{http_port}"

    def up():
        assert proc.poll() is None, "lodestar serve exited"
        with contextlib.suppress(httpx.TransportError):
            return httpx.get(base + "/healthz", timeout=2).status_code == 200
        return False

    try:
        assert wait_for(up, 60.0), "service did not come up"   # a spawned service on a busy machine
        yield base, ep
    finally:
        stop_child(proc, timeout_s=15)


def test_live_view_shows_a_moving_fleet_in_chromium(service, tmp_path):
    base, ep = service
    map_id = httpx.post(base + "/maps", json=ROOM, params={"name": "room"}, timeout=30).json()["map_id"]
    grid = grid_from_json(ROOM)
    browser = DevTools(tmp_path / "profile")
    fleet_done = threading.Event()
    outcome: dict = {}

    def fleet() -> None:
        tasks = [FleetTask(SimRobot(rid, *start, max_speed=0.6), goal) for rid, start, goal in ROBOTS]
        try:
            with zenoh.open(make_config("client", connect=[ep])) as session:
                outcome["result"] = run_fleet(session, tasks, grid=grid, map_id=map_id, duration=60.0,
                                              rate_hz=40.0, wait_controller_s=30.0)
        finally:
            fleet_done.set()

    runner = threading.Thread(target=fleet, name="fleet", daemon=True)
    try:
        browser.call("Page.enable")
        browser.call("Page.navigate", url=base + "/")
        assert wait_for(lambda: browser.js("window.lodestarLive ? window.lodestarLive.frames : 0"), 20.0), \
            "the page received no frame"
        runner.start()

        def table():
            return browser.js("[...document.querySelectorAll('#robots tbody tr')]"
                              ".map(tr => [tr.dataset.id, tr.dataset.state])")

        ids = {rid for rid, _, _ in ROBOTS}
        first = wait_for(lambda: (lambda t: t if {i for i, _ in t} == ids else None)(table()), 30.0)
        assert first, f"the robot table does not list every robot: {table()}"
        assert browser.js("window.lodestarLive.mapId") == map_id   # the map the robots drive on

        # two screenshots a second apart, while robots drive
        def moving():
            robots = browser.js("window.lodestarLive.robots()")
            return robots if sum(r["state"] == "navigating" for r in robots.values()) >= 2 else None

        assert wait_for(moving, 30.0), f"robots never drove: {table()}"
        pos_a, shot_a = _robots_on_screen(browser), browser.screenshot()
        frames_a = browser.js("lodestarLive.frames")
        t_a = time.monotonic()
        stats_a = httpx.get(base + "/live/stats", timeout=5).json()
        assert wait_for(lambda: time.monotonic() - t_a >= 1.0
                        and browser.js("lodestarLive.frames") > frames_a + 5, 10.0)
        pos_b, shot_b = _robots_on_screen(browser), browser.screenshot()
        rate = browser.js("lodestarLive.rate")
        stats_b = httpx.get(base + "/live/stats", timeout=5).json()

        changed = np.abs(shot_a - shot_b).max(axis=2) > 40
        moved = [rid for rid in ids
                 if np.hypot(pos_b[rid]["x"] - pos_a[rid]["x"], pos_b[rid]["y"] - pos_a[rid]["y"]) > 5]
        assert len(moved) >= 2, (pos_a, pos_b)
        for rid in moved:  # the footprint left one place and arrived at another
            for p in (pos_a[rid], pos_b[rid]):
                x, y, r = int(p["x"]), int(p["y"]), int(p["r"]) + 3
                assert changed[max(y - r, 0):y + r, max(x - r, 0):x + r].any(), (rid, p)
        # a wall far from every robot (the room's lower-left corner) is unchanged
        corner = browser.js("lodestarLive.toPage(0.05, 0.05)")
        cx, cy = int(corner["x"]), int(corner["y"])
        assert not changed[cy - 3:cy + 1, cx:cx + 4].any()
        assert shot_a[cy - 2, cx + 2].sum() < 3 * 100, "the map's wall is not drawn where it belongs"

        # the server built a frame at every tick of its 20 Hz schedule, or counted the tick late (drift-free:
        # +-1 frame over the window), and the page got them (>= 10 per second; 20 on a quiet box)
        span = stats_b["t"] - stats_a["t"]     # on the server's clock: no HTTP latency in the window
        assert span >= 1.0
        server_rate = (stats_b["frames"] - stats_a["frames"]) / span
        late_rate = (stats_b["late_frames"] - stats_a["late_frames"]) / span
        assert server_rate + late_rate >= 0.9 * stats_b["rate_hz"], (server_rate, late_rate, stats_b)
        assert rate >= 0.8 * min(server_rate, stats_b["rate_hz"]), (rate, server_rate)
        print(f"live view: page {rate:.1f} frames/s, server {server_rate:.1f} built + {late_rate:.1f} "
              f"late/s, build {stats_b['build_ms_mean']} ms mean")

        # states change over time: every robot arrives
        def arrived():
            t = table()
            return t if all(s == "reached" for _, s in t) else None

        last = wait_for(arrived, 60.0)
        assert last, f"states did not change to reached: first {first}, now {table()}"
        assert dict(first) != dict(last)
        assert fleet_done.wait(30.0) and outcome["result"].ok, outcome
        assert browser.js("document.getElementById('conn').textContent") == "live"
    finally:
        browser.close()
        if runner.is_alive():
            runner.join(timeout=30)


def _robots_on_screen(browser: DevTools) -> dict:
    """Page position and footprint radius [px] of every robot, from the page's own transform."""
    return browser.js("(() => { const L = window.lodestarLive, out = {}, rs = L.robots();"
                      " for (const [id, r] of Object.entries(rs)) { const p = L.toPage(r.x, r.y);"
                      " const q = L.toPage(r.x + 0.2, r.y); out[id] = {x: p.x, y: p.y, r: q.x - p.x}; }"
                      " return out; })()")

