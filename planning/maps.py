"""Map file formats: MovingAI .map, ROS map_server YAML + image, PNG/PGM, .npy, JSON.

Every loader returns an `OccupancyGrid` or raises a `MapError` whose message
names the problem (`InvalidMap`; `MapTooLarge` when the map has more cells than
``max_cells``). Conventions follow DESIGN section 2: MovingAI and JSON rows are
used as they are (row j is the j-th line), images are flipped so that the top
row of the picture is the highest y.

ROS map_server maps are read with the exact rules of Nav2's ``map_io.cpp``
(``loadMapYaml`` + ``loadMapFromFile``), which produce a Nav2 occupancy value
per cell (-1 unknown, 0..100). The value becomes one of our three states the
way Nav2's ``costmap_2d`` static layer does with its defaults
(``lethal_cost_threshold`` 100, ``trinary_costmap`` true,
``track_unknown_space`` true): 100 is occupied, -1 unknown, anything else free.
For each mode, with ``shade`` the pixel's brightness in [0, 1] (the mean of its
R, G, B channels, plus its opacity in trinary mode when the image has an alpha
channel) and ``p = 1 - shade`` (``p = shade`` with ``negate``):

- trinary: ``p > occupied_thresh`` occupied, ``p < free_thresh`` free, else unknown;
- scale: a pixel that is not fully opaque is unknown; ``p > occupied_thresh``
  occupied, ``p < free_thresh`` free, else the value
  ``rint((p - free) / (occupied - free) * 100)``, which is 100 (occupied) only
  in the top half percent of that band (p >= free + 0.995 (occupied - free))
  and free below it;
- raw: the value is ``round(shade * 255)`` (the grey level itself, negate and
  alpha ignored): 100 occupied, 0..99 free, above 100 unknown.

The comparisons are strict, as in ``map_io.cpp`` (its header comment says
``>=``/``<=``; the code, which Nav2 runs, says ``<``).
"""

from __future__ import annotations

import io
import logging
import math
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from planning.errors import InvalidMap, InvalidRequest, MapTooLarge, shown
from planning.grid import DEFAULT_MAX_CELLS, OccupancyGrid
from planning.parsers import image_format, parse_json, parse_yaml

__all__ = [
    "grid_from_image",
    "grid_from_json",
    "grid_from_npy",
    "grid_from_ros_yaml",
    "grid_to_json",
    "grid_to_ros",
    "load_map",
    "load_map_bytes",
    "parse_json",
    "parse_movingai",
]

log = logging.getLogger(__name__)

#: MovingAI terrain characters (movingai.com/benchmarks/formats.html) and '?' unknown.
#: '.' and 'G' are ground, 'S' swamp (passable from ground); '@' and 'O' are out of
#: bounds, 'T' trees; 'W' water is not passable from ground, so blocked here.
FREE_CHARS = frozenset(".GS")
BLOCKED_CHARS = frozenset("@OTW")
UNKNOWN_CHARS = frozenset("?")
MAP_CHARS = FREE_CHARS | BLOCKED_CHARS | UNKNOWN_CHARS

#: Extensions read as images. Whatever the name, only PNG and Netpbm (PGM, PPM, PBM) bytes are decoded.
IMAGE_EXTS = (".png", ".pgm", ".ppm", ".pbm")
YAML_EXTS = (".yaml", ".yml")

_NUMERIC_KEYS = {"resolution", "negate", "occupied_thresh", "free_thresh"}
_OVERRIDES = {"resolution", "origin", "negate", "occupied_thresh", "free_thresh", "mode"}
_IMAGE_ONLY = {"negate", "occupied_thresh", "free_thresh", "mode"}

_LUT_VALID = np.zeros(256, bool)
_LUT_VALID[[ord(c) for c in MAP_CHARS]] = True
_LUT_BLOCKED = np.zeros(256, bool)
_LUT_BLOCKED[[ord(c) for c in BLOCKED_CHARS]] = True


# -- small validators ---------------------------------------------------------


def _is_number(v: Any) -> bool:
    if not isinstance(v, int | float) or isinstance(v, bool):
        return False
    try:
        return math.isfinite(v)
    except OverflowError:  # an int beyond float range
        return False


def _check_cells(w: int, h: int, max_cells: int, source: str) -> None:
    if w * h > max_cells:
        raise MapTooLarge(f"{source}: map of {w} x {h} = {w * h} cells exceeds the limit of "
                          f"{max_cells} cells")


def _resolution(v: Any, source: str) -> float:
    if not _is_number(v) or v <= 0:
        raise InvalidMap(f"{source}: resolution must be a positive number of metres per cell, got {shown(v)}")
    return float(v)


def _origin(v: Any, source: str, *, sizes: tuple[int, ...] = (2, 3)) -> tuple[float, float]:
    """(x, y) of an origin given as [x, y] or [x, y, yaw]; a non-zero yaw is ignored with a warning."""
    what = " or ".join({2: "[x, y]", 3: "[x, y, yaw]"}[n] for n in sizes)
    if not isinstance(v, list | tuple) or len(v) not in sizes or not all(_is_number(c) for c in v):
        n = "three numbers" if sizes == (3,) else "two or three numbers"
        raise InvalidMap(f"{source}: origin must be {n} {what}, got {shown(v)}")
    if len(v) == 3 and v[2] != 0:
        # Nav2's own docs: "many parts of the system currently ignore yaw"; so do we, loudly.
        log.warning("%s: origin yaw %r rad is ignored (grids are axis-aligned)", source, v[2])
    return float(v[0]), float(v[1])


def _thresholds(occupied: Any, free: Any, source: str) -> tuple[float, float]:
    for name, v in (("occupied_thresh", occupied), ("free_thresh", free)):
        if not _is_number(v) or not 0.0 <= v <= 1.0:
            raise InvalidMap(f"{source}: {name} must be a number in [0, 1], got {shown(v)}")
    if free >= occupied:
        raise InvalidMap(f"{source}: free_thresh {free} must be below occupied_thresh {occupied}")
    return float(occupied), float(free)


def _negate(v: Any, source: str) -> bool:
    if isinstance(v, bool) or (isinstance(v, int) and v in (0, 1)):
        return bool(v)
    raise InvalidMap(f"{source}: negate must be 0 or 1, got {shown(v)}")


def _mode(v: Any, source: str) -> str:
    if v not in ("trinary", "scale", "raw"):
        raise InvalidMap(f"{source}: mode must be trinary, scale or raw, got {shown(v)}")
    return v


def _check_overrides(overrides: Mapping[str, Any], allowed: set[str], kind: str) -> None:
    unknown = set(overrides) - _OVERRIDES
    if unknown:
        raise TypeError(f"unknown map override {sorted(unknown)[0]!r} (expected one of {sorted(_OVERRIDES)})")
    extra = set(overrides) - allowed
    if extra:
        raise InvalidRequest(f"{sorted(extra)[0]} does not apply to {kind} maps")


# -- MovingAI and JSON: one character a cell ------------------------------------


def _rows_to_grid(rows: list[str], width: int | None, resolution: float, origin, source: str,
                  max_cells: int) -> OccupancyGrid:
    if not rows:
        raise InvalidMap(f"{source}: the map has no rows")
    w = len(rows[0]) if width is None else width
    if w == 0:
        raise InvalidMap(f"{source}: the map has zero width")
    _check_cells(w, len(rows), max_cells, source)
    for j, row in enumerate(rows):
        if len(row) != w:
            raise InvalidMap(f"{source}: row {j} has {len(row)} cells, expected {w}")
    text = "".join(rows)
    raw = text.encode("utf-8", errors="replace")
    if len(raw) != len(text):  # a non-ASCII character somewhere
        k = next(k for k, ch in enumerate(text) if ord(ch) > 127)
        raise InvalidMap(f"{source}: unknown map character {text[k]!r} in row {k // w} column {k % w}")
    codes = np.frombuffer(raw, dtype=np.uint8).reshape(len(rows), w)
    valid = _LUT_VALID[codes]
    if not valid.all():
        j, i = np.unravel_index(int(np.argmin(valid)), valid.shape)
        raise InvalidMap(f"{source}: unknown map character {chr(codes[j, i])!r} in row {j} column {i}")
    unknown = codes == ord("?")
    return OccupancyGrid(_LUT_BLOCKED[codes], resolution, origin, unknown if unknown.any() else None)


def parse_movingai(text: str, *, resolution: float = 1.0, origin=(0.0, 0.0), source: str = "map",
                   max_cells: int = DEFAULT_MAX_CELLS) -> OccupancyGrid:
    """Parse the text of a MovingAI ``.map`` file (CRLF or LF, final newline optional).

    Parameters
    ----------
    text : str
        The file: ``type octile``, ``height H``, ``width W``, ``map``, then H rows
        of W terrain characters.
    resolution : float
        Cell size [m / cell] given to the grid (MovingAI files have none).
    origin : tuple of float
        World (x, y) [m] of the lower-left corner of cell (0, 0).
    source : str
        Name used in error messages.
    max_cells : int
        Largest accepted map, in cells.

    Returns
    -------
    OccupancyGrid
        MovingAI cell (x, y) is cell (i, j) unchanged: row j of the file is row j
        of the grid ('y down' in their pictures is only a drawing convention).
        '.', 'G', 'S' are free; '@', 'O', 'T', 'W' blocked; '?' unknown.

    Raises
    ------
    InvalidMap
        Header missing or wrong, wrong number of rows, a row of the wrong length,
        an unknown character.
    MapTooLarge
        More than ``max_cells`` cells.

    Examples
    --------
    >>> g = parse_movingai("type octile\\r\\nheight 2\\r\\nwidth 3\\r\\nmap\\r\\n..@\\r\\nT..")
    >>> g.occupied.astype(int).tolist()
    [[0, 0, 1], [1, 0, 0]]
    """
    lines = text.split("\n")
    lines = [ln[:-1] if ln.endswith("\r") else ln for ln in lines]
    while lines and lines[-1] == "":
        lines.pop()
    header: dict[str, str] = {}
    k = 0
    while k < len(lines) and lines[k].strip().lower() != "map":
        parts = lines[k].split()
        if len(parts) != 2 or parts[0].lower() not in ("type", "height", "width"):
            raise InvalidMap(f"{source}: bad header line {k + 1}: {shown(lines[k][:60])} "
                             "(expected 'type octile', 'height H', 'width W', then 'map')")
        header[parts[0].lower()] = parts[1]
        k += 1
    if k == len(lines):
        raise InvalidMap(f"{source}: header has no 'map' line")
    for key in ("type", "height", "width"):
        if key not in header:
            raise InvalidMap(f"{source}: header misses '{key}'")
    try:
        h, w = int(header["height"]), int(header["width"])
    except ValueError as exc:
        raise InvalidMap(f"{source}: header height and width must be integers, got "
                         f"{shown(header['height'])} and {shown(header['width'])}") from exc
    if h <= 0 or w <= 0:
        raise InvalidMap(f"{source}: header height and width must be positive, got {h} x {w}")
    _check_cells(w, h, max_cells, source)
    rows = lines[k + 1:]
    while rows and rows[-1] == "":
        rows.pop()
    if len(rows) != h:
        raise InvalidMap(f"{source}: header says height {h} but the map has {len(rows)} rows")
    return _rows_to_grid(rows, w, resolution, origin, source, max_cells)


def grid_from_json(obj: Any, *, source: str = "map", max_cells: int = DEFAULT_MAX_CELLS,
                   **overrides) -> OccupancyGrid:
    """Build a grid from the JSON form of DESIGN section 2.

    Parameters
    ----------
    obj : dict
        ``{"resolution": 0.05, "origin": [x, y], "rows": ["..@@..", ...]}``;
        ``rows[j]`` is row j (the first string is the lowest y); characters as in
        MovingAI plus '?' unknown. ``resolution`` defaults to 1, ``origin`` to [0, 0].
    source : str
        Name used in error messages.
    max_cells : int
        Largest accepted map, in cells.
    **overrides
        ``resolution`` [m / cell] and ``origin`` (x, y) [m] replace the object's.

    Raises
    ------
    InvalidMap
        Not an object, an unknown key, bad rows, resolution or origin.
    MapTooLarge
        More than ``max_cells`` cells.

    Examples
    --------
    >>> g = grid_from_json({"resolution": 0.5, "origin": [0, 0], "rows": ["..", "@."]})
    >>> g.occupied.astype(int).tolist(), g.resolution
    ([[0, 0], [1, 0]], 0.5)
    """
    _check_overrides(overrides, {"resolution", "origin"}, "JSON")
    if not isinstance(obj, dict):
        raise InvalidMap(f"{source}: a JSON map must be an object, got {type(obj).__name__}")
    unknown_keys = set(obj) - {"resolution", "origin", "rows"}
    if unknown_keys:
        raise InvalidMap(f"{source}: unknown key {shown(sorted(unknown_keys)[0])} in JSON map "
                         "(expected resolution, origin, rows)")
    if "rows" not in obj:
        raise InvalidMap(f"{source}: missing key 'rows'")
    rows = obj["rows"]
    if not isinstance(rows, list) or not all(isinstance(r, str) for r in rows):
        raise InvalidMap(f"{source}: 'rows' must be a list of strings")
    obj = {**obj, **overrides}
    res = _resolution(obj.get("resolution", 1.0), source)
    origin = _origin(obj.get("origin", [0.0, 0.0]), source)
    return _rows_to_grid(rows, None, res, origin, source, max_cells)


def grid_to_json(grid: OccupancyGrid) -> dict:
    """The JSON form of ``grid`` (inverse of `grid_from_json`).

    >>> import numpy as np
    >>> grid_to_json(OccupancyGrid(np.array([[False, True]]), 0.5))["rows"]
    ['.@']
    """
    chars = np.full(grid.shape, ".", dtype="<U1")
    chars[grid.occupied] = "@"
    if grid.unknown is not None:
        chars[grid.unknown & ~grid.occupied] = "?"
    return {"resolution": grid.resolution, "origin": list(grid.origin), "rows": ["".join(r) for r in chars]}


# -- images with Nav2 map_server semantics --------------------------------------


def _open_image(data: bytes, source: str, max_cells: int):
    """Pillow image of ``data`` (PNG or Netpbm only), size-checked before its pixels are decoded."""
    from PIL import Image, UnidentifiedImageError

    fmt = image_format(data, source)
    try:
        img = Image.open(io.BytesIO(data), formats=[fmt])
        w, h = img.size
        _check_cells(w, h, max_cells, source)
        img.load()
    except MapTooLarge:
        raise
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError, Image.DecompressionBombError) as exc:
        raise InvalidMap(f"{source}: cannot read the image: {exc}") from exc
    return img


def _nav2_lut(size: int, n: int, top: float, *, mode: str, negate: bool, occupied_thresh: float,
              free_thresh: float) -> np.ndarray:
    """Nav2 occupancy value (int8: -1 or 0..100) for every channel sum 0 .. size - 1 of n channels."""
    # as map_io: the mean of the integer channel values, then scaled to [0, 1]
    shade = (np.arange(size, dtype=np.float64) / n) / top
    occ = shade if negate else 1.0 - shade
    if mode == "raw":
        pct = np.floor(shade * 255.0 + 0.5)  # std::round; shade >= 0
        return np.where(pct <= 100, pct, -1).astype(np.int8)
    values = np.full(size, -1, np.int8)
    values[occ < free_thresh] = 0
    if mode == "scale":
        mid = (occ >= free_thresh) & (occ <= occupied_thresh)
        values[mid] = np.rint((occ[mid] - free_thresh) / (occupied_thresh - free_thresh) * 100.0)
    values[occ > occupied_thresh] = 100
    return values


def _nav2_values(img, *, mode: str, negate: bool, occupied_thresh: float, free_thresh: float) -> np.ndarray:
    """Nav2 ``loadMapFromFile`` occupancy values (int8: -1 or 0..100), image rows top-down.

    The value depends on the pixel only through the sum of its channels, so it
    is looked up in a table of every possible sum: exact, and no float image.
    """
    has_alpha = img.mode in ("RGBA", "LA", "PA", "La", "RGBa") or "transparency" in img.info
    opacity = None
    if img.mode in ("I;16", "I;16B", "I;16L", "I") and not has_alpha:
        total = np.clip(np.asarray(img), 0, 65535).astype(np.int32)
        n, top = 1, 65535
    elif img.mode == "L" and not has_alpha:
        total, n, top = np.asarray(img), 1, 255  # grey v: mean(v, v, v) = v exactly
    else:
        arr = np.asarray(img.convert("RGBA" if has_alpha else "RGB"))
        total = arr[..., 0].astype(np.uint16) + arr[..., 1] + arr[..., 2]
        n, top = 3, 255
        if has_alpha:
            opacity = arr[..., 3]
            if mode == "trinary":
                total += opacity  # map_io averages opacity in with the colours in trinary mode
                n = 4
    lut = _nav2_lut(n * top + 1, n, float(top), mode=mode, negate=negate, occupied_thresh=occupied_thresh,
                    free_thresh=free_thresh)
    values = lut[total]
    if mode == "scale" and opacity is not None:
        values[opacity < 255] = -1
    return values


def grid_from_image(data: bytes, *, resolution: float = 1.0, origin=(0.0, 0.0), negate: bool = False,
                    occupied_thresh: float = 0.65, free_thresh: float = 0.25, mode: str = "trinary",
                    source: str = "image", max_cells: int = DEFAULT_MAX_CELLS) -> OccupancyGrid:
    """Decode a PNG/PGM occupancy image with Nav2 map_server semantics.

    A bare image is a ROS map with the map_server defaults: dark is occupied,
    light free, mid grey unknown (see the module notes for the exact rules).

    Parameters
    ----------
    data : bytes
        The image file: PNG or Netpbm (PGM P2/P5, PPM P3/P6, PBM P1/P4), known by its
        first bytes whatever its name; any other format is refused before decoding.
    resolution : float
        Cell size [m / cell].
    origin : tuple of float
        World (x, y) [m] of the lower-left corner of the image (cell (0, 0)).
    negate : bool
        Light is occupied instead of dark.
    occupied_thresh, free_thresh : float
        Thresholds on the occupancy ``p`` in [0, 1], free_thresh < occupied_thresh.
    mode : {"trinary", "scale", "raw"}
        Nav2's map mode.
    source : str
        Name used in error messages.
    max_cells : int
        Largest accepted map, in cells (checked before decoding the pixels).

    Returns
    -------
    OccupancyGrid
        The image's top row is the highest y: rows are flipped on load.

    Raises
    ------
    InvalidMap
        The image cannot be decoded, or a parameter is out of range.
    MapTooLarge
        More than ``max_cells`` pixels.

    Examples
    --------
    >>> from PIL import Image
    >>> buf = io.BytesIO()
    >>> Image.frombytes("L", (3, 2), bytes([0, 255, 128, 255, 255, 255])).save(buf, "PNG")
    >>> g = grid_from_image(buf.getvalue(), resolution=0.1)
    >>> g.occupied.astype(int).tolist(), g.unknown.astype(int).tolist()
    ([[0, 0, 0], [1, 0, 0]], [[0, 0, 0], [0, 0, 1]])
    """
    mode = _mode(mode, source)
    negate = _negate(negate, source)
    occupied_thresh, free_thresh = _thresholds(occupied_thresh, free_thresh, source)
    resolution = _resolution(resolution, source)
    origin = _origin(origin, source)
    img = _open_image(data, source, max_cells)
    values = np.flipud(_nav2_values(img, mode=mode, negate=negate, occupied_thresh=occupied_thresh,
                                    free_thresh=free_thresh))
    unknown = values == -1
    return OccupancyGrid(values >= 100, resolution, origin, unknown if unknown.any() else None)


def _yaml_number(v: Any) -> Any:
    """A string scalar that reads as a number becomes that number, as yaml-cpp's ``as<double>()`` does.

    PyYAML follows YAML 1.1, where ``1e-09`` (no dot) is a string; Nav2's
    yaml-cpp reads it as a double.
    """
    if isinstance(v, str):
        try:
            return float(v) if any(c in v for c in ".eE") or v.strip().lower() in ("nan", "inf") else int(v)
        except ValueError:
            return v
    return v


def grid_from_ros_yaml(yaml_text: str, image_loader: Callable[[str], bytes], *, source: str = "yaml",
                       max_cells: int = DEFAULT_MAX_CELLS, **overrides) -> OccupancyGrid:
    """Build a grid from a ROS map_server YAML text, as Nav2's ``loadMapYaml`` reads it.

    Parameters
    ----------
    yaml_text : str
        Keys ``image``, ``resolution``, ``origin`` [x, y, yaw], ``negate``,
        ``occupied_thresh``, ``free_thresh`` (all required, as in Nav2) and the
        optional ``mode`` (default trinary). Other keys are ignored.
    image_loader : callable
        ``image_loader(name) -> bytes`` returns the bytes of the YAML's ``image``
        (a path relative to the YAML, or the name of an uploaded file); it may
        raise `InvalidMap` when the image is missing.
    source : str
        Name used in error messages.
    max_cells : int
        Largest accepted map, in cells.
    **overrides
        Replace YAML values: ``resolution``, ``origin``, ``negate``,
        ``occupied_thresh``, ``free_thresh``, ``mode``.

    Raises
    ------
    InvalidMap
        Bad YAML, a missing key, a bad value (origin not three numbers,
        thresholds out of range or free >= occupied, ...), an unreadable image.
    MapTooLarge
        More than ``max_cells`` cells.
    """
    _check_overrides(overrides, _OVERRIDES, "ROS")
    meta = parse_yaml(yaml_text, source)
    if not isinstance(meta, dict):
        raise InvalidMap(f"{source}: a ROS map YAML must be a mapping of keys to values")
    meta = {k: _yaml_number(v) if k in _NUMERIC_KEYS else v for k, v in meta.items()}
    if isinstance(meta.get("origin"), list):
        meta["origin"] = [_yaml_number(v) for v in meta["origin"]]
    meta = {**meta, **overrides}
    for key in ("image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh"):
        if key not in meta:
            raise InvalidMap(f"{source}: missing key '{key}'")
    image = meta["image"]
    if not isinstance(image, str) or not image:
        raise InvalidMap(f"{source}: image must be a file name, got {shown(image)}")
    res = _resolution(meta["resolution"], source)
    origin = _origin(meta["origin"], source, sizes=(3,) if "origin" not in overrides else (2, 3))
    occ_th, free_th = _thresholds(meta["occupied_thresh"], meta["free_thresh"], source)
    negate = _negate(meta["negate"], source)
    mode = _mode(meta.get("mode", "trinary"), source)
    data = image_loader(image)
    return grid_from_image(data, resolution=res, origin=origin, negate=negate, occupied_thresh=occ_th,
                           free_thresh=free_th, mode=mode, source=f"{source}: {image}", max_cells=max_cells)


def grid_to_ros(grid: OccupancyGrid, image: str) -> tuple[str, bytes]:
    """ROS map_server files for ``grid``: (YAML text, binary PGM bytes), as Nav2's map_saver writes them.

    Trinary: free cells 254, occupied 0, unknown 205; the top image row is the
    highest y. The YAML says free_thresh 0.196, as ROS 1's map_saver did: with
    Nav2's default 0.25 the unknown grey 205 (p = 0.196) would load as free.
    ``image`` is the file name written into the YAML. Loading the pair with
    `grid_from_ros_yaml` gives back the same cells.

    >>> import numpy as np
    >>> g = OccupancyGrid(np.array([[True, False]]), 0.1, (1.0, 2.0))
    >>> text, pgm = grid_to_ros(g, "m.pgm")
    >>> grid_from_ros_yaml(text, lambda name: pgm).occupied.tolist()
    [[True, False]]
    """
    pix = np.full(grid.shape, 254, np.uint8)
    if grid.unknown is not None:
        pix[grid.unknown] = 205
    pix[grid.occupied] = 0
    pix = np.flipud(pix)
    pgm = f"P5\n{grid.width} {grid.height}\n255\n".encode("ascii") + pix.tobytes()
    import yaml

    meta = {"image": image, "mode": "trinary", "resolution": grid.resolution,
            "origin": [grid.origin[0], grid.origin[1], 0.0], "negate": 0, "occupied_thresh": 0.65,
            "free_thresh": 0.196}
    text = yaml.safe_dump(meta, sort_keys=False, default_flow_style=None)
    return text, pgm


# -- .npy -------------------------------------------------------------------------


def grid_from_npy(data: bytes, *, resolution: float = 1.0, origin=(0.0, 0.0), source: str = "npy",
                  max_cells: int = DEFAULT_MAX_CELLS) -> OccupancyGrid:
    """Build a grid from the bytes of a ``.npy`` file holding a 2-D occupancy array.

    Parameters
    ----------
    data : bytes
        A ``.npy`` file (no pickles) of shape (height, width) indexed [j, i]
        (row j grows with world y, no flip): dtype bool (True = occupied), or an
        integer dtype holding only 0 (free) and 1 (occupied), as masks saved
        with ``astype(np.uint8)`` do. Floats and other values are rejected
        rather than guessed at.
    resolution : float
        Cell size [m / cell].
    origin : tuple of float
        World (x, y) [m] of the lower-left corner of cell (0, 0).

    Raises
    ------
    InvalidMap
        Not a .npy file, not 2-D, or a dtype or values other than the above.
    MapTooLarge
        More than ``max_cells`` cells.

    >>> buf = io.BytesIO(); np.save(buf, np.array([[0, 1]], np.uint8))
    >>> grid_from_npy(buf.getvalue()).occupied.tolist()
    [[False, True]]
    """
    resolution = _resolution(resolution, source)
    origin = _origin(origin, source)
    f = io.BytesIO(data)
    try:
        version = np.lib.format.read_magic(f)
        read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                       else np.lib.format.read_array_header_2_0)
        shape, _, dtype = read_header(f)  # the header only: the size is checked before loading
    except (ValueError, OSError, SyntaxError) as exc:
        raise InvalidMap(f"{source}: not a valid .npy file: {exc}") from exc
    if len(shape) != 2:
        raise InvalidMap(f"{source}: a .npy map must be 2-D (height, width), got shape {shape}")
    _check_cells(shape[1], shape[0], max_cells, source)
    if dtype != np.bool_ and dtype.kind not in "iu":
        raise InvalidMap(f"{source}: a .npy map must have dtype bool or integer 0/1, got {dtype}")
    try:
        arr = np.load(io.BytesIO(data), allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise InvalidMap(f"{source}: not a valid .npy file: {exc}") from exc
    if arr.dtype != np.bool_:
        bad = (arr != 0) & (arr != 1)
        if bad.any():
            j, i = np.unravel_index(int(np.argmax(bad)), bad.shape)
            raise InvalidMap(f"{source}: an integer .npy map may hold only 0 and 1, got {arr[j, i]} "
                             f"at row {j} column {i}")
    return OccupancyGrid(arr.astype(bool), resolution, origin)


# -- entry points -------------------------------------------------------------------


def _kind(filename: str) -> str:
    ext = os.path.splitext(filename)[1].lower()
    if ext in YAML_EXTS:
        return "yaml"
    if ext == ".map":
        return "movingai"
    if ext in IMAGE_EXTS:
        return "image"
    if ext in (".npy", ".json"):
        return ext[1:]
    raise InvalidMap(f"{shown(filename)}: unknown map format {shown(ext) if ext else '(no extension)'} "
                     "(expected .yaml, .map, .png, .pgm, .ppm, .npy or .json)")


def _decode_text(data: bytes, source: str) -> str:
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InvalidMap(f"{source}: not a text file ({exc.reason} at byte {exc.start})") from exc


def _from_bytes(kind: str, data: bytes, source: str, max_cells: int, overrides: dict) -> OccupancyGrid:
    if kind == "movingai":
        _check_overrides(overrides, {"resolution", "origin"}, "MovingAI")
        return parse_movingai(_decode_text(data, source), source=source, max_cells=max_cells, **overrides)
    if kind == "image":
        _check_overrides(overrides, _OVERRIDES, "image")
        return grid_from_image(data, source=source, max_cells=max_cells, **overrides)
    if kind == "npy":
        _check_overrides(overrides, {"resolution", "origin"}, ".npy")
        return grid_from_npy(data, source=source, max_cells=max_cells, **overrides)
    if kind == "json":
        obj = parse_json(data, source=source)
        return grid_from_json(obj, source=source, max_cells=max_cells, **overrides)
    raise AssertionError(kind)


def _read_file(path: Path, source: str, what: str = "map file") -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError as exc:
        raise InvalidMap(f"{source}: {what} {str(path)!r} not found") from exc
    except OSError as exc:
        raise InvalidMap(f"{source}: cannot read {what} {str(path)!r}: {exc.strerror or exc}") from exc


def load_map(path: str | os.PathLike, *, max_cells: int = DEFAULT_MAX_CELLS, **overrides) -> OccupancyGrid:
    """Load a map file, choosing the format by its extension.

    Parameters
    ----------
    path : str or path-like
        ``.yaml``/``.yml`` (ROS map_server: YAML + PGM/PNG, Nav2 semantics),
        ``.map`` (MovingAI), ``.png``/``.pgm``/``.ppm``/``.pbm`` (a bare image:
        dark = occupied), ``.npy`` (bool or 0/1 array indexed [j, i]),
        ``.json`` (DESIGN section 2).
    max_cells : int
        Largest accepted map, in cells.
    **overrides
        ``resolution`` [m / cell] and ``origin`` (x, y) [m] for every format
        (MovingAI, .npy and bare images have none of their own: 1 m and (0, 0));
        ``negate``, ``occupied_thresh``, ``free_thresh``, ``mode`` for images
        and ROS YAML (they replace the YAML's values).

    Returns
    -------
    OccupancyGrid

    Raises
    ------
    InvalidMap
        The file (or the YAML's image) is missing or unreadable, or not a valid
        map; the message names the problem.
    MapTooLarge
        The map has more than ``max_cells`` cells.
    InvalidRequest
        An override that does not apply to the format (``negate`` for a MovingAI map).

    Examples
    --------
    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as d:
    ...     p = Path(d, "tiny.map")
    ...     _ = p.write_text("type octile\\nheight 1\\nwidth 2\\nmap\\n.@\\n")
    ...     load_map(p, resolution=0.5).occupied.tolist()
    [[False, True]]
    """
    p = Path(path)
    source = str(p)
    kind = _kind(p.name)
    if kind != "yaml":
        return _from_bytes(kind, _read_file(p, source), source, max_cells, overrides)
    text = _decode_text(_read_file(p, source), source)

    def loader(name: str) -> bytes:
        ip = Path(name) if os.path.isabs(name) else p.parent / name
        return _read_file(ip, source, "image")

    return grid_from_ros_yaml(text, loader, source=source, max_cells=max_cells, **overrides)


def load_map_bytes(data: bytes, filename: str, *, yaml_text: str | None = None,
                   max_cells: int = DEFAULT_MAX_CELLS, **overrides) -> OccupancyGrid:
    """Load a map from the bytes of an upload, choosing the format by ``filename``.

    The in-memory twin of `load_map`, for the HTTP service: no temporary files.

    Parameters
    ----------
    data : bytes
        The file: MovingAI ``.map``, an image (``.png``, ``.pgm``, ...), ``.npy``
        or ``.json``; with ``yaml_text``, the image the YAML names.
    filename : str
        The uploaded file's name; only its extension (and, with ``yaml_text``,
        its base name) is used.
    yaml_text : str, optional
        A ROS map_server YAML whose ``image`` names ``filename`` (compared by
        base name, so ``image: maps/w.pgm`` matches an upload called ``w.pgm``).
    max_cells : int
        Largest accepted map, in cells.
    **overrides
        As for `load_map`.

    Raises
    ------
    InvalidMap
        Not a valid map; the YAML names another image than ``filename``; a YAML
        file given as ``data`` without its image.
    MapTooLarge
        More than ``max_cells`` cells.

    Examples
    --------
    >>> load_map_bytes(b'{"rows": ["..", ".@"]}', "m.json").occupied.tolist()
    [[False, False], [False, True]]
    """
    source = (filename or "upload")[:200]
    if yaml_text is None:
        kind = _kind(filename or "upload")
        if kind == "yaml":
            raise InvalidMap(f"{source}: a ROS map YAML needs its image: upload both files")
        return _from_bytes(kind, data, source, max_cells, overrides)

    def loader(name: str) -> bytes:
        if os.path.basename(name.replace("\\", "/")) != os.path.basename(filename.replace("\\", "/")):
            raise InvalidMap(f"yaml: image {shown(name)} is not the uploaded file {shown(filename)}")
        return data

    return grid_from_ros_yaml(yaml_text, loader, source="yaml", max_cells=max_cells, **overrides)
