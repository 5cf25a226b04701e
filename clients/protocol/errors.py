"""The one error of the wire protocol: `ProtocolError`."""

from __future__ import annotations

__all__ = ["ProtocolError"]


class ProtocolError(ValueError):
    """A key or payload that does not follow the protocol; the message names the problem."""


# Shown (in tracebacks, reprs, doctests) under the import path users know.
ProtocolError.__module__ = "clients.protocol"
