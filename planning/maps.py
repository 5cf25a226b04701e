"""Map file formats: MovingAI .map, ROS map_server YAML + image, PNG/PGM, .npy, JSON.

Every loader returns an `OccupancyGrid` or raises a `MapError` whose message
names the problem (`InvalidMap`; `MapTooLarge` when the map has more cells than
``max_cells``). Conventions follow docs/architecture.md section 2: MovingAI and JSON rows are
used as they are (row j is the j-th line), images are flipped so that the top
row of the picture is the highest y.

This module holds the one-character-a-cell formats (MovingAI, JSON) and the
entry points `load_map` / `load_map_bytes`, which choose the format by file
extension. ROS YAML, images and ``.npy`` live in `planning.ros_maps` (with the
exact Nav2 ``map_io.cpp`` semantics), the shared field validators in
`planning.map_fields`; every public name is importable from here as before.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from planning.errors import InvalidMap, shown
from planning.grid import DEFAULT_MAX_CELLS, OccupancyGrid
from planning.map_fields import (
    _LUT_BLOCKED,
    _LUT_VALID,
    _OVERRIDES,
    IMAGE_EXTS,
    YAML_EXTS,
    _check_cells,
    _check_overrides,
    _origin,
    _resolution,
)
from planning.parsers import parse_json
from planning.ros_maps import grid_from_image, grid_from_npy, grid_from_ros_yaml, grid_to_ros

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
    """Build a grid from the JSON form of docs/architecture.md section 2.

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
        ``.json`` (docs/architecture.md section 2).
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
