"""Issue 15: every page Lodestar serves renders without internet.

A real headless Chromium loads ``/docs`` and ``/redoc`` from a `lodestar serve`
process with the network restricted to 127.0.0.1: every other host is
unresolvable, and the browser's proxy is a local recorder that refuses every
connection and keeps its request line, so any request that tried to leave the
machine (a CDN script, a font, a favicon) is caught and named. FastAPI's own
CDN page, loaded the same way, is the control that shows such requests are
seen. A second test reads every HTML page the app serves and checks that none
names an outside host.

Chromium's own housekeeping (its component updater, network time and sign-in
probes, `BROWSER_HOSTS`) still goes out with every flag that disables
background networking set; those requests name no page and are left out.
"""

from __future__ import annotations

import re
import shutil
import socket
import subprocess
import threading

import pytest
from _svc import running

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
LOCAL_HOSTS = {"127.0.0.1", "localhost", "[::1]"}
#: Hosts Debian's Chromium contacts on its own, whatever page it shows (seen here: the first four).
BROWSER_HOSTS = {"update.googleapis.com", "accounts.google.com", "clients2.google.com",
                 "content-autofill.googleapis.com", "safebrowsing.googleapis.com",
                 "optimizationguide-pa.googleapis.com", "redirector.gvt1.com", "edgedl.me.gvt1.com"}


_REFUSAL = b"HTTP/1.1 502 Bad Gateway\r\nContent-Length: 0\r\nConnection: close\r\n\r\n"


class _RecordingProxy:
    """A TCP listener on 127.0.0.1 that records the first line of each connection and refuses it."""

    def __init__(self) -> None:
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.requests: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self.sock.accept()
            except OSError:
                continue
            with conn:
                conn.settimeout(2.0)
                try:
                    line = conn.recv(4096).split(b"\r\n", 1)[0].decode("latin-1")
                    conn.sendall(_REFUSAL)
                except OSError:
                    line = "(no request line)"
                self.requests.append(line)

    def page_requests(self) -> list[str]:
        """Recorded request lines, less Chromium's own housekeeping (`BROWSER_HOSTS`)."""
        def host(line: str) -> str:
            target = line.split(" ")[1] if line.count(" ") >= 2 else line
            return re.sub(r"^[a-z]+://", "", target).split("/")[0].split(":")[0]

        return [ln for ln in self.requests if host(ln) not in BROWSER_HOSTS]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.sock.close()


@pytest.fixture
def proxy():
    p = _RecordingProxy()
    yield p
    p.close()


def _dump_dom(url: str, proxy_port: int, profile) -> str:
    """The DOM of ``url`` after the page's scripts ran, from headless Chromium restricted to 127.0.0.1."""
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           "--disable-dev-shm-usage", "--disable-extensions",
           "--disable-features=NetworkTimeServiceQuerying,AutofillServerCommunication,OptimizationHints",
           f"--user-data-dir={profile}",
           f"--proxy-server=http://127.0.0.1:{proxy_port}",
           "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
           "--virtual-time-budget=30000", "--dump-dom", url]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium installed (.ci/run installs Debian's 'chromium')")
def test_docs_and_redoc_render_with_the_network_restricted_to_localhost(serve, proxy, tmp_path):
    server = serve()
    docs = _dump_dom(server.url + "/docs", proxy.port, tmp_path / "profile-docs")
    paths = set(re.findall(r'class="opblock-summary-path" data-path="([^"]+)"', docs))
    expected = {"/plan", "/prune", "/paths/validate", "/maps", "/maps/{map_id}", "/healthz"}
    assert expected <= paths, docs[-3000:]
    redoc = _dump_dom(server.url + "/redoc", proxy.port, tmp_path / "profile-redoc")
    assert "redoc-wrap" in redoc and "api-content" in redoc
    assert "Plan a path" in redoc and "/paths/validate" in redoc
    assert proxy.page_requests() == [], f"requests that tried to leave the machine: {proxy.requests}"


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium installed (.ci/run installs Debian's 'chromium')")
def test_the_restricted_browser_sees_a_cdn_page_reach_out(proxy, tmp_path):
    """The control: FastAPI's default /docs page (assets on a CDN) renders nothing; its requests are seen."""
    from fastapi.openapi.docs import get_swagger_ui_html

    page = tmp_path / "cdn-docs.html"
    page.write_bytes(get_swagger_ui_html(openapi_url="/openapi.json", title="cdn").body)
    dom = _dump_dom(page.as_uri(), proxy.port, tmp_path / "profile-cdn")
    assert "opblock-summary-path" not in dom
    assert any("cdn.jsdelivr.net" in line for line in proxy.page_requests()), proxy.requests


_URL = re.compile(r"""(?:https?:|wss?:|ftp:)?//([A-Za-z0-9.\-\[\]:]+)""")


@pytest.mark.anyio
async def test_no_served_html_names_an_outside_host(settings):
    async with running(settings) as api:
        pages = {}
        for route in api.app.routes:
            path = getattr(route, "path", "")
            if "GET" not in (getattr(route, "methods", None) or ()) or "{" in path:
                continue
            r = await api.get(path)
            if r.headers.get("content-type", "").startswith("text/html"):
                pages[path] = r.text
        assert {"/docs", "/redoc"} <= set(pages), sorted(pages)
        for path, html in pages.items():
            hosts = {h.split(":")[0] if not h.startswith("[") else h for h in _URL.findall(html)}
            outside = sorted(h for h in hosts if h and h not in LOCAL_HOSTS)
            assert outside == [], f"{path} names outside hosts: {outside}"
        # the assets the pages name are served by the app itself
        for asset in ("swagger-ui-bundle.js", "swagger-ui.css", "redoc.standalone.js", "favicon.png"):
            r = await api.get(f"/docs-static/{asset}")
            assert r.status_code == 200 and len(r.content) > 1000, asset
        assert (await api.get("/favicon.ico")).status_code == 200
