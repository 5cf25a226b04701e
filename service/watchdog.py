"""The controller node's health signal: a watchdog thread on the tick's heartbeat.

The tick thread calls `TickWatchdog.beat` when a tick starts and when it ends.
A watchdog thread checks the heartbeat's age every ``limit_s / 10`` (at most
every 50 ms); when it exceeds ``limit_s`` the node is *unhealthy* and
``on_stall`` runs (the node withdraws its liveliness token
``lodestar/alive/controller/{id}``, so robots, fleets and a standby controller
see a hung loop as they see a dead process); when beats resume ``on_recover``
runs (the token is declared again, and robots re-send their goals as they do
for any controller that appears). A tick that runs longer than ``limit_s`` is
a stall as well.

The watchdog runs on its own thread and takes no lock the tick holds, so it
fires whatever the tick is blocked on (a slow plan, a stuck publication, a
debugger).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

__all__ = ["TickWatchdog"]

log = logging.getLogger(__name__)


class TickWatchdog:
    """Health from the tick's heartbeat (monotonic seconds).

    Parameters
    ----------
    limit_s : float
        Heartbeat age [s] beyond which the node is unhealthy.
    on_stall, on_recover : callable(age_s)
        Run on the watchdog thread at the transitions (exceptions are logged).
    name : str
        Thread name.
    """

    def __init__(self, limit_s: float, on_stall: Callable[[float], None], on_recover: Callable[[float], None],
                 *, name: str = "lodestar-node-watchdog") -> None:
        if not limit_s > 0:
            raise ValueError(f"watchdog limit must be > 0 s, got {limit_s}")
        self.limit_s = float(limit_s)
        self._on_stall, self._on_recover = on_stall, on_recover
        self._beat = time.monotonic()
        self._healthy = True
        self._reason: str | None = None
        self._stalls = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def beat(self) -> None:
        """The tick is alive (call at each tick's start and end)."""
        self._beat = time.monotonic()

    def age(self) -> float:
        """Seconds since the last beat."""
        return time.monotonic() - self._beat

    @property
    def healthy(self) -> bool:
        return self._healthy

    @property
    def reason(self) -> str | None:
        """Why the node is unhealthy (None while healthy)."""
        return self._reason

    @property
    def stalls(self) -> int:
        """Stalls seen so far."""
        return self._stalls

    def start(self) -> TickWatchdog:
        self._beat = time.monotonic()
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout)

    def check(self) -> None:
        """One check (the thread calls it; tests may too)."""
        age = self.age()
        if age > self.limit_s and self._healthy:
            self._healthy = False
            self._stalls += 1
            self._reason = f"controller tick has not run for more than {self.limit_s:g} s"
            log.error("controller tick stalled (no tick for %.2f s): liveliness token withdrawn", age)
            self._call(self._on_stall, age)
        elif age <= self.limit_s and not self._healthy:
            self._healthy = True
            self._reason = None
            log.warning("controller tick running again: liveliness token declared again")
            self._call(self._on_recover, age)

    def _call(self, fn: Callable[[float], None], age: float) -> None:
        try:
            fn(age)
        except Exception:  # the watchdog must outlive whatever its callbacks hit
            log.exception("watchdog callback failed")

    def _run(self) -> None:
        step = min(0.05, self.limit_s / 10.0)
        while not self._stop.wait(step):
            self.check()
