"""Strict JSON decoding and the field validators every message uses (private)."""

from __future__ import annotations

import json
import math
from typing import Any

from clients.protocol.errors import ProtocolError


def _reject_constant(name: str) -> Any:
    raise ProtocolError(f"{name} is not allowed")


_DECODER = json.JSONDecoder(parse_constant=_reject_constant)


def _loads(kind: str, payload: bytes | bytearray | memoryview | str, limit: int) -> dict[str, Any]:
    n = len(payload)
    if n > limit:
        raise ProtocolError(f"{kind}: message of {n} bytes is larger than the limit of {limit} bytes")
    try:
        text = payload if isinstance(payload, str) else bytes(payload).decode("utf-8")
        obj = _DECODER.decode(text)
    except ProtocolError as exc:
        raise ProtocolError(f"{kind}: {exc}") from None
    except (ValueError, UnicodeDecodeError, RecursionError) as exc:
        raise ProtocolError(f"{kind}: bad JSON: {exc}") from None
    if type(obj) is not dict:
        raise ProtocolError(f"{kind}: expected a JSON object, got {type(obj).__name__}")
    return obj


def _check_fields(kind: str, obj: dict[str, Any], required: frozenset[str], optional: frozenset[str]) -> None:
    keys = obj.keys()
    if keys == required:
        return
    missing = required - keys
    if missing:
        raise ProtocolError(f"{kind}: missing field {sorted(missing)[0]!r}")
    extra = keys - required - optional
    if extra:
        raise ProtocolError(f"{kind}: unknown field {sorted(extra)[0]!r}")


def _num(kind: str, name: str, v: Any) -> float:
    t = type(v)
    if t is float:
        if v - v != 0.0:  # inf - inf and nan - nan are nan
            raise ProtocolError(f"{kind}: field {name!r} is not finite")
        return v
    if t is int:
        try:
            return float(v)
        except OverflowError:
            raise ProtocolError(f"{kind}: field {name!r} is too large") from None
    raise ProtocolError(f"{kind}: field {name!r} must be a number, got {_tname(v)}")


def _tname(v: Any) -> str:
    if isinstance(v, bool):
        return "a bool"
    if v is None:
        return "null"
    return {str: "a string", list: "an array", dict: "an object", int: "an integer",
            float: "a number"}.get(type(v), type(v).__name__)


def _int(kind: str, name: str, v: Any) -> int:
    if type(v) is not int:
        raise ProtocolError(f"{kind}: field {name!r} must be an integer, got {_tname(v)}")
    if not -(2**63) <= v < 2**63:
        raise ProtocolError(f"{kind}: field {name!r} is out of range")
    return v


def _str(kind: str, name: str, v: Any, max_len: int = 256) -> str:
    if type(v) is not str:
        raise ProtocolError(f"{kind}: field {name!r} must be a string, got {_tname(v)}")
    if len(v) > max_len:
        raise ProtocolError(f"{kind}: field {name!r} is longer than {max_len} characters")
    return v


def _choice(kind: str, name: str, v: Any, choices: tuple[str, ...]) -> str:
    _str(kind, name, v)
    if v not in choices:
        raise ProtocolError(f"{kind}: field {name!r} must be one of {', '.join(choices)}; got {v[:40]!r}")
    return v


def _list(kind: str, name: str, v: Any) -> list[Any]:
    if type(v) is not list:
        raise ProtocolError(f"{kind}: field {name!r} must be an array, got {_tname(v)}")
    return v


def _xy(kind: str, name: str, v: Any) -> tuple[float, float]:
    _list(kind, name, v)
    if len(v) != 2:
        raise ProtocolError(f"{kind}: field {name!r} must be [x, y]")
    return (_num(kind, name, v[0]), _num(kind, name, v[1]))


def _dumps(kind: str, obj: dict[str, Any]) -> bytes:
    try:
        return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()
    except ValueError as exc:
        raise ProtocolError(f"{kind}: cannot encode: {exc}") from None


def _finite(kind: str, name: str, v: float) -> float:
    if not math.isfinite(v):
        raise ProtocolError(f"{kind}: field {name!r} is not finite")
    return v
