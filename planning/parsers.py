"""Bounded parsers for untrusted map input: JSON, ROS map YAML, and the image formats maps may use.

Every way these inputs can fail becomes a `LodestarError` that names the
problem, with bounded work, where the input enters (issue 13): integers of
more digits than Python converts, nesting deeper than the recursion limit,
``NaN``/``Infinity``, YAML anchors and aliases (an alias bomb expands 600
bytes into gigabytes), and image formats other than PNG and Netpbm (a TIFF or
an EPS behind a ``.png`` name would reach Pillow's other decoders, Ghostscript
for EPS). `planning.maps` reads maps through them; the HTTP service decodes
its JSON request bodies with `parse_json` too.
"""

from __future__ import annotations

import json
import sys
from typing import Any

from planning.errors import InvalidMap, LodestarError, shown

__all__ = ["MAX_YAML_BYTES", "MAX_YAML_DEPTH", "image_format", "parse_json", "parse_yaml"]

#: Largest ROS map YAML accepted [bytes] (a real one is a few hundred bytes).
MAX_YAML_BYTES = 64 * 1024
#: Deepest nesting accepted in a map YAML (a real one nests 2 deep: ``origin: [x, y, yaw]``).
MAX_YAML_DEPTH = 16


def _clip(message: str, limit: int = 400) -> str:
    """A parser's own message on one line, at most ``limit`` characters (it may quote the input)."""
    text = " ".join(message.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


class _Refused(ValueError):
    """A JSON value the bounded parser refuses (the message says which)."""


def _json_int(text: str) -> int:
    limit = sys.get_int_max_str_digits() or 4300
    if len(text.lstrip("-")) > limit:
        raise _Refused(f"an integer of {len(text.lstrip('-'))} digits (more than {limit})")
    return int(text)


def _json_constant(name: str) -> float:
    raise _Refused(f"{name} is not a JSON number (JSON has no NaN or Infinity)")


def parse_json(data: bytes | str, *, source: str = "JSON",
               error: type[LodestarError] = InvalidMap) -> Any:
    """Decode JSON text with bounded work, raising ``error`` (a `LodestarError`) that names the problem.

    Every way Python's `json` can fail is caught here, where the input
    enters: syntax errors, bytes that are not UTF-8, integers of more digits
    than Python converts (4300), nesting deeper than the interpreter's
    recursion limit (about 1000), and the non-standard ``NaN``/``Infinity``
    literals, which are refused.

    Parameters
    ----------
    data : bytes or str
        The JSON text (bytes are decoded as UTF-8/16/32, as `json.loads` does).
    source : str
        Name used in error messages.
    error : type
        The `LodestarError` raised: `InvalidMap` for map files,
        `InvalidRequest` for request bodies.

    Examples
    --------
    >>> parse_json(b'{"rows": ["."]}')
    {'rows': ['.']}
    >>> parse_json("[" * 100000)
    Traceback (most recent call last):
    ...
    planning.errors.InvalidMap: JSON: not valid JSON: nested too deeply (at most about 1000 levels)
    """
    try:
        return json.loads(data, parse_int=_json_int, parse_constant=_json_constant)
    except RecursionError as exc:
        raise error(f"{source}: not valid JSON: nested too deeply (at most about 1000 levels)") from exc
    except _Refused as exc:
        raise error(f"{source}: not valid JSON: {exc}") from exc
    except json.JSONDecodeError as exc:
        raise error(f"{source}: not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from exc
    except (UnicodeDecodeError, ValueError, TypeError) as exc:
        raise error(f"{source}: not valid JSON: {_clip(str(exc))}") from exc


def _yaml_loaders():
    """The event loader and the document loader for map YAML: libyaml's C ones where PyYAML has them.

    The pure-Python parser spends about 0.3 CPU s on a 45 kB flow sequence;
    libyaml's about 0.05 s. The C composer cannot be hooked, so the bounds
    (no anchors or aliases, nesting at most `MAX_YAML_DEPTH`) are checked on
    the event stream first, by `_check_yaml_events`, and the document is
    composed only when they hold.
    """
    import yaml

    base = getattr(yaml, "CSafeLoader", yaml.SafeLoader)

    class MapYamlLoader(base):
        def construct_yaml_int(self, node):
            try:
                return super().construct_yaml_int(node)
            except ValueError:  # more digits than Python converts: left as text, refused by its key's check
                return self.construct_scalar(node)

    MapYamlLoader.add_constructor("tag:yaml.org,2002:int", MapYamlLoader.construct_yaml_int)
    return base, MapYamlLoader


def _check_yaml_events(yaml_text: str, loader) -> None:
    """Raise `yaml.composer.ComposerError` at the first anchor, alias or level past `MAX_YAML_DEPTH`.

    Reads the event stream lazily, so a 5000-deep document stops near level
    17 (libyaml's scanner, reading ahead, may stop it first at its own limit
    of 1000 levels: named the same way).
    """
    import yaml

    def refuse(problem: str, mark) -> yaml.composer.ComposerError:
        return yaml.composer.ComposerError(None, None, problem, mark)

    depth = 0
    try:
        for event in yaml.parse(yaml_text, Loader=loader):
            if isinstance(event, yaml.AliasEvent) or getattr(event, "anchor", None) is not None:
                raise refuse("anchors and aliases (&name, *name) are not allowed in a map YAML",
                             event.start_mark)
            if isinstance(event, yaml.CollectionStartEvent):
                depth += 1
                if depth > MAX_YAML_DEPTH:
                    raise refuse(f"nested deeper than {MAX_YAML_DEPTH} levels", event.start_mark)
            elif isinstance(event, yaml.CollectionEndEvent):
                depth -= 1
    except yaml.composer.ComposerError:
        raise
    except yaml.YAMLError as exc:
        if "nesting depth" not in str(exc):
            raise
        mark = getattr(exc, "problem_mark", None)
        raise refuse(f"nested deeper than {MAX_YAML_DEPTH} levels", mark) from exc


def parse_yaml(yaml_text: str, source: str) -> Any:
    """The YAML document of a ROS map, parsed with bounded work; raises `InvalidMap`.

    At most `MAX_YAML_BYTES` characters and `MAX_YAML_DEPTH` levels; anchors
    and aliases are refused; an integer of more digits than Python converts
    stays text (so the key's own check names it).

    >>> parse_yaml("resolution: 0.05\\norigin: [0, 0, 0]", "m.yaml")
    {'resolution': 0.05, 'origin': [0, 0, 0]}
    >>> try:
    ...     parse_yaml("a: &x [1]\\nb: *x", "m.yaml")
    ... except InvalidMap as exc:
    ...     print(exc.detail[:79])
    m.yaml: not valid YAML: anchors and aliases (&name, *name) are not allowed in a
    """
    import yaml

    if len(yaml_text) > MAX_YAML_BYTES:
        raise InvalidMap(f"{source}: a ROS map YAML of {len(yaml_text)} characters is over the limit of "
                         f"{MAX_YAML_BYTES}")
    try:
        events, document = _yaml_loaders()
        _check_yaml_events(yaml_text, events)
        return yaml.load(yaml_text, Loader=document)  # noqa: S506 - a (C)SafeLoader subclass
    except yaml.YAMLError as exc:
        raise InvalidMap(f"{source}: not valid YAML: {_clip(str(exc))}") from exc
    except (ValueError, RecursionError) as exc:  # e.g. an integer of more than 4300 digits
        raise InvalidMap(f"{source}: not valid YAML: {_clip(str(exc))}") from exc


#: Decoded image formats: (magic bytes, Pillow format). Netpbm is P1..P6 (PBM, PGM, PPM, plain or raw).
_ACCEPTED_IMAGES = ((b"\x89PNG\r\n\x1a\n", "PNG"),
                    *((b"P%d" % k, "PPM") for k in range(1, 7)))
#: Formats recognised only to be named in the refusal.
_REFUSED_IMAGES = ((b"II*\x00", "TIFF"), (b"MM\x00*", "TIFF"), (b"%!PS", "EPS"), (b"\xc5\xd0\xd3\xc6", "EPS"),
                   (b"\xff\xd8\xff", "JPEG"), (b"GIF87a", "GIF"), (b"GIF89a", "GIF"), (b"BM", "BMP"),
                   (b"RIFF", "RIFF/WebP"), (b"%PDF", "PDF"), (b"\x00\x00\x01\x00", "ICO"),
                   (b"8BPS", "PSD"), (b"\x00\x00\x00\x0cjP", "JPEG 2000"), (b"\xffO\xffQ", "JPEG 2000"),
                   (b"qoif", "QOI"), (b"DDS ", "DDS"), (b"#define", "XBM"), (b"/* XPM", "XPM"))


def image_format(data: bytes, source: str) -> str:
    """The Pillow format of ``data`` when it is PNG or Netpbm by its magic bytes; else `InvalidMap`."""
    for magic, fmt in _ACCEPTED_IMAGES:
        if data.startswith(magic):
            return fmt
    found = next((name for magic, name in _REFUSED_IMAGES if data.startswith(magic)), None)
    what = f"a {found} image" if found else f"not a PNG or PGM/PPM image (it starts {shown(data[:8])})"
    raise InvalidMap(f"{source}: cannot read the image: {what}; only PNG and PGM/PPM images are read as maps")
