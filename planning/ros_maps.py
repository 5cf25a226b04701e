"""ROS map_server maps (YAML + image), bare PNG/PGM images and ``.npy`` arrays as `OccupancyGrid`.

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
from collections.abc import Callable
from typing import Any

import numpy as np

from planning.errors import InvalidMap, MapTooLarge, shown
from planning.grid import DEFAULT_MAX_CELLS, OccupancyGrid
from planning.map_fields import (
    _NUMERIC_KEYS,
    _OVERRIDES,
    _check_cells,
    _check_overrides,
    _mode,
    _negate,
    _origin,
    _resolution,
    _thresholds,
)
from planning.parsers import image_format, parse_yaml

__all__ = ["grid_from_image", "grid_from_npy", "grid_from_ros_yaml", "grid_to_ros"]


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
