"""Small HTTP client helpers for the planning service (docs/architecture.md section 4), over httpx.

Used by the fleet runner and the demo to upload a map, fetch it back for
random goals, and ask for a plan. The service's error bodies
``{"error": CODE, "detail": ...}`` become the matching `planning.errors`
class here, at the border, so callers catch one exception tree.

>>> from clients.http import error_from_body
>>> type(error_from_body({"error": "MAP_NOT_FOUND", "detail": "no map abc"})).__name__
'MapNotFound'
"""

from __future__ import annotations

import os
import time
from typing import Any

import httpx

from planning import errors as _errors
from planning.errors import InvalidRequest, LodestarError
from planning.grid import OccupancyGrid
from planning.maps import grid_from_json, grid_to_json, load_map

__all__ = ["ServiceClient", "ServiceUnavailableError", "error_from_body"]


class ServiceUnavailableError(LodestarError):
    """The service did not answer (connection refused, timeout, not healthy in time)."""

    code = "SERVICE_UNAVAILABLE"


_CODE_TO_CLASS: dict[str, type[LodestarError]] = {
    cls.code: cls
    for cls in vars(_errors).values()
    if isinstance(cls, type) and issubclass(cls, LodestarError) and cls is not LodestarError
}


def error_from_body(body: Any, *, status: int | None = None) -> LodestarError:
    """The `LodestarError` subclass named by a service error body (docs/architecture.md section 4)."""
    if isinstance(body, dict) and isinstance(body.get("error"), str):
        cls = _CODE_TO_CLASS.get(body["error"], LodestarError)
        err = cls(str(body.get("detail", "")))
        if cls is LodestarError:
            err.code = body["error"]
        return err
    return LodestarError(f"unexpected HTTP {status} answer: {str(body)[:200]}")


class ServiceClient:
    """A synchronous client of one Lodestar service.

    Parameters
    ----------
    base_url : str
        For example ``"http://127.0.0.1:8000"``.
    timeout_s : float, optional
        Per-request timeout [s].
    api_key : str, optional
        Sent as ``Authorization: Bearer ...`` when the service requires it.
    transport : httpx.BaseTransport, optional
        For tests (``httpx.MockTransport``).

    Use as a context manager, or call `close`.
    """

    def __init__(self, base_url: str, *, timeout_s: float = 10.0, api_key: str | None = None,
                 transport: httpx.BaseTransport | None = None) -> None:
        headers = {"Authorization": f"Bearer {api_key}"} if api_key else {}
        self.base_url = base_url.rstrip("/")
        self._http = httpx.Client(base_url=self.base_url, timeout=timeout_s, headers=headers,
                                  transport=transport)

    def __enter__(self) -> ServiceClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    # -- plumbing --------------------------------------------------------------

    def _request(self, method: str, url: str, **kw: Any) -> Any:
        try:
            resp = self._http.request(method, url, **kw)
        except httpx.HTTPError as exc:
            raise ServiceUnavailableError(f"{method} {self.base_url}{url}: {exc}") from exc
        if resp.status_code >= 400:
            try:
                body = resp.json()
            except ValueError:
                body = resp.text
            raise error_from_body(body, status=resp.status_code)
        ctype = resp.headers.get("content-type", "")
        return resp.json() if ctype.startswith("application/json") else resp.content

    # -- API -------------------------------------------------------------------

    def healthy(self) -> bool:
        """True if ``GET /healthz`` answers 200 now."""
        try:
            return self._http.get("/healthz", timeout=2.0).status_code == 200
        except httpx.HTTPError:
            return False

    def wait_healthy(self, timeout_s: float, *, alive: Any = None) -> None:
        """Poll ``/healthz`` until it answers 200 or ``timeout_s`` [s] passes.

        ``alive``, if given, is called between polls; when it returns False (for
        example the server process died) waiting stops at once.

        Raises
        ------
        ServiceUnavailableError
            If the service is not healthy in time.
        """
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.healthy():
                return
            if alive is not None and not alive():
                raise ServiceUnavailableError(f"the service at {self.base_url} exited before it was healthy")
            time.sleep(0.1)
        raise ServiceUnavailableError(
            f"the service at {self.base_url} was not healthy within {timeout_s:g} s")

    def upload_map(self, source: str | os.PathLike | OccupancyGrid) -> dict:
        """Upload a map; return the service's ``{map_id, width, height, resolution, origin}``.

        A path is loaded locally with `planning.load_map` (any format it reads)
        and sent as a JSON grid; map ids are content-addressed, so the id is the
        one any other upload of the same cells gets.
        """
        grid = source if isinstance(source, OccupancyGrid) else load_map(source)
        return self._request("POST", "/maps", json=grid_to_json(grid))

    def get_grid(self, map_id: str) -> OccupancyGrid:
        """Fetch a stored map's cells as an `OccupancyGrid`.

        Accepts either a JSON grid body (``rows``) or one that nests it under
        ``"grid"`` or ``"map"``.
        """
        body = self._request("GET", f"/maps/{map_id}", params={"include_grid": "true"})
        if isinstance(body, dict):
            for candidate in (body, body.get("grid"), body.get("map")):
                if isinstance(candidate, dict) and "rows" in candidate:
                    return grid_from_json(candidate, source=f"map {map_id}")
        raise InvalidRequest(f"GET /maps/{map_id} did not return the map's cells")

    def plan(self, map_id: str, start: tuple[float, float], goal: tuple[float, float], *,
             frame: str = "world", robot_radius: float = 0.0, prune: bool = True) -> dict:
        """``POST /plan``; returns the service's answer (architecture section 4) or raises its error."""
        return self._request("POST", "/plan", json={
            "map_id": map_id, "start": list(start), "goal": list(goal), "frame": frame,
            "robot_radius": robot_radius, "prune": prune,
        })
