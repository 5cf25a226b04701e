"""Map file formats: MovingAI .map, ROS map_server YAML + image, PNG/PGM, .npy, JSON.

Every loader returns an `OccupancyGrid` or raises `InvalidMap` whose message
names the problem. Conventions follow DESIGN section 2: MovingAI and JSON rows
are used as they are (row j is the j-th line), images are flipped so that the
top row of the picture is the highest y.
"""

from __future__ import annotations

import io
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from planning.errors import InvalidMap
from planning.grid import DEFAULT_MAX_CELLS, OccupancyGrid

__all__ = [
    "grid_from_json",
    "grid_from_image",
    "grid_from_ros_yaml",
    "grid_to_json",
    "load_map",
    "parse_movingai",
]

#: MovingAI terrain characters (movingai.com/benchmarks/formats.html) and '?' unknown.
FREE_CHARS = frozenset(".GS")
BLOCKED_CHARS = frozenset("@OTW")
UNKNOWN_CHARS = frozenset("?")
MAP_CHARS = FREE_CHARS | BLOCKED_CHARS | UNKNOWN_CHARS


def _rows_to_grid(rows: list[str], width: int | None, resolution: float, origin, source: str,
                  max_cells: int) -> OccupancyGrid:
    if not rows:
        raise InvalidMap(f"{source}: the map has no rows")
    w = len(rows[0]) if width is None else width
    if w == 0:
        raise InvalidMap(f"{source}: the map has zero width")
    if w * len(rows) > max_cells:
        raise InvalidMap(f"{source}: map of {w} x {len(rows)} cells exceeds the limit of {max_cells} cells")
    for j, row in enumerate(rows):
        if len(row) != w:
            raise InvalidMap(f"{source}: row {j} has {len(row)} cells, expected {w}")
        bad = set(row) - MAP_CHARS
        if bad:
            ch = sorted(bad)[0]
            raise InvalidMap(f"{source}: unknown map character {ch!r} in row {j} column {row.index(ch)}")
    codes = np.frombuffer("".join(rows).encode("ascii"), dtype=np.uint8).reshape(len(rows), w)
    lut_blocked = np.zeros(256, bool)
    lut_blocked[[ord(c) for c in BLOCKED_CHARS]] = True
    unknown = codes == ord("?")
    return OccupancyGrid(lut_blocked[codes], resolution, origin, unknown if unknown.any() else None)


def parse_movingai(text: str, *, resolution: float = 1.0, origin=(0.0, 0.0), source: str = "map",
                   max_cells: int = DEFAULT_MAX_CELLS) -> OccupancyGrid:
    """Parse the text of a MovingAI ``.map`` file (CRLF or LF).

    MovingAI cell (x, y) becomes cell (i, j) unchanged: row j of the file is row j
    of the grid ('y down' in their pictures is only a drawing convention).

    >>> g = parse_movingai("type octile\\nheight 2\\nwidth 3\\nmap\\n..@\\nT..\\n")
    >>> g.occupied.astype(int).tolist()
    [[0, 0, 1], [1, 0, 0]]
    """
    lines = text.splitlines()
    header: dict[str, str] = {}
    k = 0
    while k < len(lines) and lines[k].strip().lower() != "map":
        parts = lines[k].split()
        if len(parts) != 2:
            raise InvalidMap(f"{source}: bad header line {k + 1}: {lines[k][:60]!r}")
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
        raise InvalidMap(f"{source}: height and width must be integers, got "
                         f"{header['height']!r} and {header['width']!r}") from exc
    if h <= 0 or w <= 0:
        raise InvalidMap(f"{source}: height and width must be positive, got {h} x {w}")
    if h * w > max_cells:
        raise InvalidMap(f"{source}: map of {w} x {h} cells exceeds the limit of {max_cells} cells")
    rows = lines[k + 1:]
    while rows and rows[-1] == "":
        rows.pop()
    if len(rows) != h:
        raise InvalidMap(f"{source}: header says height {h} but the map has {len(rows)} rows")
    return _rows_to_grid(rows, w, resolution, origin, source, max_cells)


def grid_from_json(obj: Any, *, source: str = "map", max_cells: int = DEFAULT_MAX_CELLS) -> OccupancyGrid:
    """Build a grid from the JSON form of DESIGN section 2.

    ``{"resolution": 0.05, "origin": [x, y], "rows": ["..@@..", ...]}``; rows[j]
    is row j (the first string is the lowest y).

    >>> g = grid_from_json({"resolution": 0.5, "origin": [0, 0], "rows": ["..", "@."]})
    >>> g.occupied.astype(int).tolist(), g.resolution
    ([[0, 0], [1, 0]], 0.5)
    """
    if not isinstance(obj, dict):
        raise InvalidMap(f"{source}: a JSON map must be an object, got {type(obj).__name__}")
    unknown_keys = set(obj) - {"resolution", "origin", "rows"}
    if unknown_keys:
        raise InvalidMap(f"{source}: unknown key {sorted(unknown_keys)[0]!r} in JSON map")
    rows = obj.get("rows")
    if not isinstance(rows, list) or not all(isinstance(r, str) for r in rows):
        raise InvalidMap(f"{source}: 'rows' must be a list of strings")
    res = obj.get("resolution", 1.0)
    if isinstance(res, bool) or not isinstance(res, int | float) or not math.isfinite(res) or res <= 0:
        raise InvalidMap(f"{source}: 'resolution' must be a positive number, got {res!r}")
    origin = obj.get("origin", [0.0, 0.0])
    if (not isinstance(origin, list | tuple) or len(origin) not in (2, 3)
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in origin)):
        raise InvalidMap(f"{source}: 'origin' must be [x, y] numbers, got {origin!r}")
    return _rows_to_grid(rows, None, float(res), tuple(origin[:2]), source, max_cells)


def grid_to_json(grid: OccupancyGrid) -> dict:
    """The JSON form of ``grid`` (inverse of `grid_from_json`)."""
    chars = np.full(grid.shape, ".", dtype="<U1")
    chars[grid.occupied] = "@"
    if grid.unknown is not None:
        chars[grid.unknown & ~grid.occupied] = "?"
    return {"resolution": grid.resolution, "origin": list(grid.origin), "rows": ["".join(r) for r in chars]}


def _read_image(data: bytes, source: str) -> np.ndarray:
    """Decode PNG/PGM bytes to (gray uint8 array (rows top-down), alpha or None)."""
    from PIL import Image, UnidentifiedImageError

    try:
        img = Image.open(io.BytesIO(data))
        img.load()
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as exc:
        raise InvalidMap(f"{source}: cannot read the image: {exc}") from exc
    return img


def grid_from_image(data: bytes, *, resolution: float = 1.0, origin=(0.0, 0.0), negate: bool = False,
                    occupied_thresh: float = 0.65, free_thresh: float = 0.25, mode: str = "trinary",
                    source: str = "image", max_cells: int = DEFAULT_MAX_CELLS) -> OccupancyGrid:
    """Decode a PNG/PGM occupancy image with Nav2 map_server semantics.

    p = (255 - v) / 255 (or v / 255 with ``negate``) from the pixel's mean
    colour; p >= occupied_thresh is occupied, p <= free_thresh free, the rest
    unknown (in "scale" mode too; "raw" takes v as percent, 0..100, above 100
    unknown). Transparent pixels are unknown. The image's top row is the
    highest y: rows are flipped on load.
    """
    if mode not in ("trinary", "scale", "raw"):
        raise InvalidMap(f"{source}: mode must be trinary, scale or raw, got {mode!r}")
    for name, v in (("occupied_thresh", occupied_thresh), ("free_thresh", free_thresh)):
        if isinstance(v, bool) or not isinstance(v, int | float) or not 0.0 <= v <= 1.0:
            raise InvalidMap(f"{source}: {name} must be a number in [0, 1], got {v!r}")
    if free_thresh >= occupied_thresh:
        raise InvalidMap(f"{source}: free_thresh {free_thresh} must be below occupied_thresh {occupied_thresh}")
    img = _read_image(data, source)
    w, h = img.size
    if w * h > max_cells:
        raise InvalidMap(f"{source}: image of {w} x {h} cells exceeds the limit of {max_cells} cells")
    alpha = None
    if img.mode in ("RGBA", "LA", "PA") or (img.mode == "P" and "transparency" in img.info):
        rgba = np.asarray(img.convert("RGBA"))
        alpha = rgba[..., 3]
        v = rgba[..., :3].astype(float).mean(axis=2)
    elif img.mode in ("I;16", "I;16B", "I;16L", "I"):
        v = np.asarray(img).astype(float) / (257.0 if np.asarray(img).max() > 255 else 1.0)
    else:
        v = np.asarray(img.convert("RGB")).astype(float).mean(axis=2)
    if mode == "raw":
        occupied = (v > 0) & (v <= 100) & (v / 100.0 >= occupied_thresh)
        unknown = v > 100
    else:
        p = v / 255.0 if negate else (255.0 - v) / 255.0
        occupied = p >= occupied_thresh
        free = p <= free_thresh
        unknown = ~occupied & ~free
    if alpha is not None:
        transparent = alpha < 255
        unknown = unknown | transparent
        occupied = occupied & ~transparent
    occupied = np.flipud(occupied)
    unknown = np.flipud(unknown)
    return OccupancyGrid(occupied, resolution, origin, unknown if unknown.any() else None)


def grid_from_ros_yaml(yaml_text: str, image_loader, *, source: str = "yaml",
                       max_cells: int = DEFAULT_MAX_CELLS, **overrides) -> OccupancyGrid:
    """Build a grid from a ROS map_server YAML text.

    ``image_loader(name) -> bytes`` returns the bytes of the YAML's ``image``
    (a path relative to the YAML, or the name of an uploaded file).
    """
    import yaml

    try:
        meta = yaml.safe_load(yaml_text)
    except yaml.YAMLError as exc:
        raise InvalidMap(f"{source}: not valid YAML: {exc}") from exc
    if not isinstance(meta, dict):
        raise InvalidMap(f"{source}: a ROS map YAML must be a mapping")
    meta.update(overrides)
    for key in ("image", "resolution", "origin"):
        if key not in meta:
            raise InvalidMap(f"{source}: missing key '{key}'")
    res = meta["resolution"]
    if isinstance(res, bool) or not isinstance(res, int | float) or not math.isfinite(res) or res <= 0:
        raise InvalidMap(f"{source}: resolution must be a positive number, got {res!r}")
    origin = meta["origin"]
    if (not isinstance(origin, list) or len(origin) != 3
            or not all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                       for v in origin)):
        raise InvalidMap(f"{source}: origin must be three numbers [x, y, yaw], got {origin!r}")
    negate = meta.get("negate", 0)
    if negate not in (0, 1, True, False):
        raise InvalidMap(f"{source}: negate must be 0 or 1, got {negate!r}")
    image = meta["image"]
    if not isinstance(image, str) or not image:
        raise InvalidMap(f"{source}: image must be a file name, got {image!r}")
    data = image_loader(image)
    return grid_from_image(
        data,
        resolution=float(res),
        origin=(float(origin[0]), float(origin[1])),
        negate=bool(negate),
        occupied_thresh=meta.get("occupied_thresh", 0.65),
        free_thresh=meta.get("free_thresh", 0.25),
        mode=meta.get("mode", "trinary"),
        source=f"{source}: {image}",
        max_cells=max_cells,
    )


def _read_bytes(path: Path, source: str) -> bytes:
    try:
        return path.read_bytes()
    except OSError as exc:
        raise InvalidMap(f"{source}: cannot read {path}: {exc.strerror or exc}") from exc


def load_map(path: str | os.PathLike, *, max_cells: int = DEFAULT_MAX_CELLS, **overrides) -> OccupancyGrid:
    """Load a map file, choosing the format by extension.

    Parameters
    ----------
    path : str or path-like
        ``.yaml``/``.yml`` (ROS map_server), ``.map`` (MovingAI), ``.png``/``.pgm``
        (dark = occupied), ``.npy`` (bool array indexed [j, i]), ``.json`` (DESIGN 2).
    max_cells : int
        Largest accepted map, in cells.
    **overrides
        ``resolution``, ``origin`` and, for images and YAML, ``negate``,
        ``occupied_thresh``, ``free_thresh``, ``mode``.

    Raises
    ------
    InvalidMap
        The file is missing, unreadable, or not a valid map; the message says why.
    """
    p = Path(path)
    source = str(p)
    ext = p.suffix.lower()
    if ext in (".yaml", ".yml"):
        text = _read_bytes(p, source).decode("utf-8", errors="replace")

        def loader(name: str) -> bytes:
            ip = Path(name) if os.path.isabs(name) else p.parent / name
            return _read_bytes(ip, source)

        return grid_from_ros_yaml(text, loader, source=source, max_cells=max_cells, **overrides)
    if ext == ".map":
        text = _read_bytes(p, source).decode("ascii", errors="replace")
        return parse_movingai(text, source=source, max_cells=max_cells, **overrides)
    if ext in (".png", ".pgm"):
        return grid_from_image(_read_bytes(p, source), source=source, max_cells=max_cells, **overrides)
    if ext == ".npy":
        try:
            arr = np.load(io.BytesIO(_read_bytes(p, source)), allow_pickle=False)
        except ValueError as exc:
            raise InvalidMap(f"{source}: not a valid .npy array: {exc}") from exc
        if arr.ndim != 2:
            raise InvalidMap(f"{source}: .npy map must be 2-D, got shape {arr.shape}")
        if arr.size > max_cells:
            raise InvalidMap(f"{source}: map of {arr.size} cells exceeds the limit of {max_cells} cells")
        if arr.dtype != bool:
            raise InvalidMap(f"{source}: .npy map must have dtype bool, got {arr.dtype}")
        return OccupancyGrid(arr, overrides.get("resolution", 1.0), overrides.get("origin", (0.0, 0.0)))
    if ext == ".json":
        try:
            obj = json.loads(_read_bytes(p, source))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise InvalidMap(f"{source}: not valid JSON: {exc}") from exc
        return grid_from_json(obj, source=source, max_cells=max_cells)
    raise InvalidMap(f"{source}: unknown map format {ext!r} (expected .yaml, .map, .png, .pgm, .npy or .json)")
