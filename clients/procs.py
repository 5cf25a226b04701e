"""Child processes of the live tools: start them, wait for them, always stop them.

The live scenario runner, the demo and the cross-process tests start the
controller node and the service as subprocesses of the ``lodestar`` command
line (``python -m service ...``, a process boundary, not an import: `clients`
never imports `service`) and the simulated robots and obstacle publishers as
spawned Python processes. Everything here stops children in a bounded time:
terminate (SIGTERM), wait, then kill.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
from collections.abc import Iterator, Sequence
from typing import IO, Any

__all__ = ["child_process", "controller_command", "lodestar_command", "stop_child"]


def lodestar_command(*args: str) -> list[str]:
    """The argv that runs ``lodestar ARGS...`` with this interpreter (works without the console script)."""
    return [sys.executable, "-m", "service", *args]


def controller_command(connect: Sequence[str], *, rate_hz: float, default_map: str | None = None,
                       mode: str | None = None, data_dir: str | os.PathLike | None = None,
                       duration: float | None = None, node_id: str | None = None,
                       extra: Sequence[str] = ()) -> list[str]:
    """The argv of ``lodestar controller`` joining the Zenoh network at ``connect`` as a client."""
    argv = ["controller", "--rate", repr(float(rate_hz))]
    for ep in connect:
        argv += ["--connect", ep]
    if default_map is not None:
        argv += ["--default-map", os.fspath(default_map)]
    if mode is not None:
        argv += ["--mode", mode]
    if data_dir is not None:
        argv += ["--data-dir", os.fspath(data_dir)]
    if duration is not None:
        argv += ["--duration", repr(float(duration))]
    if node_id is not None:
        argv += ["--node-id", node_id]
    return lodestar_command(*argv, *extra)


def stop_child(proc: Any, *, timeout_s: float = 5.0) -> None:
    """Stop a `subprocess.Popen` or `multiprocessing.Process`: terminate, wait, kill. Never raises."""
    with contextlib.suppress(Exception):
        alive = proc.poll() is None if hasattr(proc, "poll") else proc.is_alive()
        if alive:
            proc.terminate()
        if hasattr(proc, "poll"):
            try:
                proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=timeout_s)
        else:
            proc.join(timeout_s)
            if proc.is_alive():
                proc.kill()
                proc.join(timeout_s)


@contextlib.contextmanager
def child_process(argv: Sequence[str], *, stdout: IO[Any] | int | None = subprocess.DEVNULL,
                  stderr: IO[Any] | int | None = subprocess.STDOUT, env: dict[str, str] | None = None,
                  stop_timeout_s: float = 5.0) -> Iterator[subprocess.Popen]:
    """Run ``argv`` as a child for the ``with`` block; it is stopped on exit, even on Ctrl-C."""
    proc = subprocess.Popen(list(argv), stdout=stdout, stderr=stderr, env=env, stdin=subprocess.DEVNULL)
    try:
        yield proc
    finally:
        stop_child(proc, timeout_s=stop_timeout_s)
