"""The one error of the wire protocol, `ProtocolError`, and its reason codes (`REASONS`).

Every refusal (a malformed key, a payload a decoder will not take, a value an encoder will not write)
raises `ProtocolError`. Its message names the message kind, the field and the problem, e.g.
``pose: x: expected a number, got bool``; ``reason`` is a short stable code from `REASONS` a program
can count by (the controller node's Prometheus label ``lodestar_controller_dropped_messages_total
{reason=...}``), and ``field`` the path of the offending field inside the message (``"x"``,
``"tracks[3].radius"``) or None.
"""

from __future__ import annotations

__all__ = ["REASONS", "ProtocolError"]

#: reason code -> what it means. The codes are stable (documented in docs/protocol.md); new ones may be added.
REASONS: dict[str, str] = {
    "bad_json": "the payload is not JSON (or not UTF-8), or not a JSON object where one is needed",
    "too_large": "the payload is larger than the kind's byte limit (MAX_MESSAGE_BYTES or MAX_BATCH_BYTES)",
    "missing_field": "a required field is absent",
    "unknown_field": "a field the message does not have",
    "wrong_type": "a value of the wrong JSON type (a bool or string where a number belongs, ...)",
    "not_finite": "NaN, Infinity or a number beyond float64 range",
    "out_of_range": "a number outside its bounds, or a string or array longer than allowed",
    "bad_value": "a string that is not one of the allowed names (a state, kinematics, reply mode)",
    "bad_id": "an identifier (robot, fleet, source, node, worker, planner, map) that is malformed",
    "duplicate": "an id that appears twice where ids must be unique",
    "bad_shape": "arrays that do not line up (rows per id, numbers per row)",
    "bad_binary": "a binary batch (LSP1 / LSC1) that is truncated or whose header does not match its body",
    "invalid": "any other refusal",
}


class ProtocolError(ValueError):
    """A key or payload that does not follow the protocol; the message names the problem.

    Parameters
    ----------
    message : str
        What is wrong, naming the message kind and field (``"pose: x: expected a number, got bool"``).
    reason : str
        One of `REASONS` (default ``"invalid"``).
    field : str or None
        Path of the offending field inside the message (``"tracks[3].radius"``), if there is one.
    """

    def __init__(self, message: str, reason: str = "invalid", field: str | None = None) -> None:
        super().__init__(message)
        self.reason = reason
        self.field = field

    def __reduce__(self) -> tuple:  # keep reason and field through pickling (processes started with spawn)
        return (type(self), (str(self), self.reason, self.field))


# Shown (in tracebacks, reprs, doctests) under the import path users know.
ProtocolError.__module__ = "clients.protocol"
