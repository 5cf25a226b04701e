"""`Recorder`: logs Lodestar's channels to an MCAP file and/or Foxglove's live WebSocket server.

One ``foxglove.Context`` holds the channels (`channels.CHANNELS`); the MCAP
writer and the WebSocket server are two sinks of it, so what a live Foxglove
connection sees is what the file holds.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

from clients.recording.channels import schema_bytes, spec

__all__ = ["Recorder", "RecordingError"]


class RecordingError(OSError):
    """The recording could not be opened (unwritable path, port taken): the CLI's one line and exit 2."""


class Recorder:
    """Channels of one run, logged to ``mcap_path`` and/or a live server on ``127.0.0.1:foxglove_port``.

    Parameters
    ----------
    mcap_path : str or Path, optional
        MCAP file to write (overwritten); the directory must exist.
    foxglove_port : int, optional
        Start Foxglove's WebSocket server on this port (0: a free one, see `port`).
    host : str
        Address the server binds (default loopback).
    name : str
        Server name shown by Foxglove.

    Notes
    -----
    `log` is thread-safe and cheap (JSON encoding, then the SDK's queue); close the recorder
    (or use ``with``) so the MCAP file gets its summary section.
    """

    def __init__(self, mcap_path: str | Path | None = None, *, foxglove_port: int | None = None,
                 host: str = "127.0.0.1", name: str = "lodestar") -> None:
        import foxglove

        self._foxglove = foxglove
        self._ctx = foxglove.Context()
        self._channels: dict[str, Any] = {}
        self._lock = threading.Lock()
        self._writer = None
        self._server = None
        self.path = Path(mcap_path) if mcap_path is not None else None
        self.counts: dict[str, int] = {}
        if self.path is not None:
            if not self.path.parent.is_dir():
                raise RecordingError(f"--record: directory {str(self.path.parent)!r} does not exist")
            try:
                self._writer = foxglove.open_mcap(str(self.path), allow_overwrite=True, context=self._ctx)
            except Exception as exc:  # the SDK raises its own error types (FoxgloveError, OSError)
                raise RecordingError(f"--record: cannot write {str(self.path)!r}: {exc}") from exc
        if foxglove_port is not None:
            try:
                self._server = foxglove.start_server(name=name, host=host, port=int(foxglove_port),
                                                     context=self._ctx)
            except Exception as exc:
                self.close()
                raise RecordingError(f"--foxglove: cannot listen on {host}:{foxglove_port}: {exc}") from exc

    @property
    def port(self) -> int | None:
        """The live server's port (None without one)."""
        return self._server.port if self._server is not None else None

    def _channel(self, kind: str, topic: str) -> Any:
        ch = self._channels.get(topic)
        if ch is None:
            with self._lock:
                ch = self._channels.get(topic)
                if ch is None:
                    c = spec(kind)
                    schema = self._foxglove.Schema(name=c.schema, encoding="jsonschema",
                                                   data=schema_bytes(c.schema))
                    ch = self._foxglove.Channel(topic, schema=schema, message_encoding="json",
                                                context=self._ctx)
                    self._channels[topic] = ch
        return ch

    def log(self, kind: str, topic: str, msg: dict[str, Any], t_ns: int) -> None:
        """Log ``msg`` (a dict of the channel's schema) on ``topic`` at log time ``t_ns`` [ns]."""
        self._channel(kind, topic).log(msg, log_time=max(0, int(t_ns)))
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def close(self) -> None:
        """Finish the MCAP file and stop the server (idempotent)."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        if self._server is not None:
            self._server.stop()
            self._server = None
        for ch in self._channels.values():
            ch.close()
        self._channels.clear()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
