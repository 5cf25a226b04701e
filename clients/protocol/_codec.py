"""The shared JSON encoder, the one strict decode and the translation of msgspec's refusals (private).

Every message decodes through `strict_decoder` (its byte limit, then its own
``msgspec.json.Decoder``, strict: msgspec takes an int where a float is declared and nothing else:
no bools, strings or nulls for numbers, no NaN or Infinity literals, no number beyond float64
range) and encodes with `ENCODER`. On a refusal `refusal` turns
msgspec's message into ours: the kind, the field path and the problem, plus a reason code from
`REASONS`. Only the error path pays for the translation.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from typing import Any

import msgspec
import numpy as np

from clients.protocol.errors import ProtocolError
from clients.protocol.keys import ID_PATTERN
from clients.protocol.limits import KINEMATICS, MAP_ID_PATTERN, REPLIES, STATES


def _enc_hook(obj: Any) -> Any:
    if isinstance(obj, np.floating | np.integer | np.bool_):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise NotImplementedError(f"cannot encode {type(obj).__name__}")


#: The one JSON encoder of the protocol (compact UTF-8; numpy scalars and arrays as numbers and lists).
ENCODER = msgspec.json.Encoder(enc_hook=_enc_hook)


def strict_decoder(cls: type, kind: str, limit: int, post: Callable[[Any], Any] | None = None,
                   doc: str | None = None) -> staticmethod:
    """The ``decode`` of a message: the byte limit, msgspec's strict decode of ``cls``, then ``post``.

    Parameters
    ----------
    cls : type
        The message Struct.
    kind : str
        Its name in errors ("pose").
    limit : int
        Largest payload accepted [bytes]; a larger one is refused before it is parsed.
    post : callable, optional
        Applied to the decoded message (the checks a type cannot say; its result is returned).
    doc : str, optional
        The docstring.
    """
    dec = msgspec.json.Decoder(cls).decode
    errors = (msgspec.ValidationError, msgspec.DecodeError)
    if post is None:
        def decode(payload: bytes) -> Any:
            if len(payload) > limit:
                raise too_large(kind, len(payload), limit)
            try:
                return dec(payload)
            except errors as exc:
                raise refusal(kind, exc, payload) from None
    else:
        def decode(payload: bytes) -> Any:
            if len(payload) > limit:
                raise too_large(kind, len(payload), limit)
            try:
                msg = dec(payload)
            except errors as exc:
                raise refusal(kind, exc, payload) from None
            return post(msg)
    decode.__doc__ = doc or (f"The `{cls.__name__}` in ``payload`` (bytes, bytearray, memoryview or str).\n\n"
                             f"Raises `ProtocolError` (with ``reason`` and ``field``) if it is not a valid "
                             f"one, or is larger than {limit} bytes.")
    decode.__qualname__ = f"{cls.__name__}.decode"
    decode.__module__ = cls.__module__
    return staticmethod(decode)


def finite(*values: float) -> bool:
    """True if every value is a finite number (one sum on the common path)."""
    try:
        if math.isfinite(sum(values)):
            return True
        return all(math.isfinite(v) for v in values)  # the sum of large finite numbers may overflow
    except TypeError:
        return False


def not_finite(kind: str) -> ProtocolError:
    return ProtocolError(f"{kind}: cannot encode a number that is not finite", "not_finite")


def too_large(kind: str, n: int, limit: int) -> ProtocolError:
    return ProtocolError(f"{kind}: message of {n} bytes is larger than the limit of {limit} bytes",
                         "too_large")


# ----------------------------------------------------------------- msgspec message -> ProtocolError

_AT = re.compile(r"^(?P<msg>.*?)(?: - at `\$(?P<path>[^`]*)`)?$", re.S)
_TYPE_NAMES = {"float": "a number", "int": "an integer", "str": "a string", "bool": "bool", "null": "null",
               "array": "an array", "object": "an object"}
_GOT_NAMES = {"float": "a number", "int": "an integer", "str": "a string", "array": "an array",
              "object": "an object"}
_PATTERNS = {ID_PATTERN: "1..64 characters of [A-Za-z0-9_-]",
             MAP_ID_PATTERN: "1..128 characters of [A-Za-z0-9_.:-]"}
#: field name -> its allowed values, for "not one of" messages
_CHOICES = {"state": STATES, "states": STATES, "kinematics": KINEMATICS, "reply": REPLIES}
_EXPECTED_GOT = re.compile(r"Expected `(?P<exp>[^`]+)`, got `(?P<got>[^`]+)`")
_MISSING = re.compile(r"Object missing required field `(?P<f>.*)`", re.S)
_UNKNOWN = re.compile(r"Object contains unknown field `(?P<f>.*)`", re.S)
_BOUND = re.compile(r"Expected `(?P<exp>float|int)` (?P<op>[<>]=?) (?P<lim>\S+)")
_LENGTH = re.compile(r"Expected `(?P<exp>str|array|object)` of length (?P<op>[<>]=?) ?(?P<lim>\d+)")
_EXACT_LEN = re.compile(r"Expected `array` of length (?P<n>\d+)$")
_REGEX = re.compile(r"Expected `str` matching regex '(?P<pat>.*)'")
_ENUM = re.compile(r"Invalid (?:enum )?value (?P<v>.*)")
_BYTE = re.compile(r"\(byte (?P<n>\d+)\)")


def _human(exp: str) -> str:
    return " or ".join(_TYPE_NAMES.get(t, f"`{t}`") for t in exp.split(" | "))


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def refusal(kind: str, exc: Exception, payload: Any = b"") -> ProtocolError:
    """The `ProtocolError` for a msgspec refusal of ``payload`` as a ``kind`` message."""
    text = str(exc)
    if isinstance(exc, msgspec.ValidationError):
        return _validation(kind, text)
    # DecodeError: not JSON. NaN and Infinity literals are not JSON either: say so by name.
    m = _BYTE.search(text)
    if m is not None:
        at = int(m["n"])
        near = bytes(memoryview(payload)[max(0, at - 1):at + 9]) if not isinstance(payload, str) else \
            payload[max(0, at - 1):at + 9].encode("utf-8", "replace")
        for lit in (b"NaN", b"Infinity"):
            if lit in near:
                return ProtocolError(f"{kind}: {lit.decode()} is not allowed ({text})", "not_finite")
    return ProtocolError(f"{kind}: bad JSON: {text}", "bad_json")


def _validation(kind: str, text: str) -> ProtocolError:
    m = _AT.match(text)
    msg, path = (m["msg"], (m["path"] or "").lstrip(".")) if m else (text, "")
    field: str | None = path or None
    if (g := _EXPECTED_GOT.fullmatch(msg)) is not None:
        got = g["got"]
        detail, reason = f"expected {_human(g['exp'])}, got {_GOT_NAMES.get(got, got)}", "wrong_type"
        if not path and g["exp"] == "object":
            reason = "bad_json"  # the payload is JSON, but not an object
            detail = f"expected a JSON object, got {_GOT_NAMES.get(got, got)}"
    elif (g := _MISSING.fullmatch(msg)) is not None:
        field = _join(path, g["f"])
        detail, reason = f"missing field {g['f']!r}", "missing_field"
    elif (g := _UNKNOWN.fullmatch(msg)) is not None:  # a name the sender chose: shown at most 64 characters
        name = g["f"][:64]
        field = _join(path, name)
        detail, reason = f"unknown field {name!r}", "unknown_field"
    elif msg == "Number out of range":
        detail, reason = "not finite (a number beyond float64 range)", "not_finite"
    elif (g := _BOUND.fullmatch(msg)) is not None:
        detail, reason = f"expected {_human(g['exp'])} {g['op']} {g['lim']}", "out_of_range"
    elif (g := _EXACT_LEN.fullmatch(msg)) is not None:
        detail, reason = f"expected an array of {g['n']} numbers", "bad_shape"
    elif (g := _LENGTH.fullmatch(msg)) is not None:
        unit = "characters" if g["exp"] == "str" else "items"
        detail, reason = f"expected {_human(g['exp'])} of {g['op']} {g['lim']} {unit}", "out_of_range"
    elif (g := _REGEX.fullmatch(msg)) is not None:
        detail, reason = f"expected {_PATTERNS.get(g['pat'], 'a match of ' + g['pat'])}", "bad_id"
    elif (g := _ENUM.fullmatch(msg)) is not None:
        name = re.sub(r"\[\d+\]$", "", path.rsplit(".", 1)[-1])
        choices = _CHOICES.get(name)
        detail = f"got {g['v'][:60]}" + (f", expected one of {', '.join(choices)}" if choices else "")
        reason = "bad_value"
    else:  # e.g. a check in a __post_init__
        detail, reason = msg, "invalid"
    where = f"{path}: " if path else ""
    return ProtocolError(f"{kind}: {where}{detail}", reason, field)
