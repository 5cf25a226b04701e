"""Pictures of maps with paths, trajectories, robots and markers (Pillow, PNG).

One drawing function serves every picture Lodestar makes: ``lodestar plan
--png``, the HTTP ``GET /maps/{id}/render.png``, the scenario simulator's
``--png`` and the demo's summary picture.

Geometry is given in the world frame in metres (x right, y up), as everywhere
in Lodestar; pass ``frame="cell"`` to give cells (i, j) instead (drawn at the
cell centres, radii in cells). The picture is north up: image row 0 is the
highest y. Each cell is drawn as a square of ``scale`` pixels.

Examples
--------
>>> import numpy as np
>>> from planning import OccupancyGrid
>>> g = OccupancyGrid(np.zeros((10, 20), bool), resolution=0.5)
>>> png = render_map(g, paths=[Polyline([(0.25, 0.25), (9.75, 4.75)], label="plan")],
...                  discs=[Disc((5.0, 2.5), 0.4)], markers=[Marker((0.25, 0.25), "start")])
>>> png[:8] == b"\\x89PNG\\r\\n\\x1a\\n"
True
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from planning.grid import OccupancyGrid

__all__ = ["PALETTE", "Disc", "Marker", "Polyline", "render_image", "render_map"]

Color = tuple[int, int, int] | tuple[int, int, int, int] | str

#: Colours given to paths and trajectories without one, in order.
PALETTE: tuple[tuple[int, int, int], ...] = (
    (31, 119, 180), (214, 39, 40), (44, 160, 44), (255, 127, 14), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (23, 190, 207), (188, 189, 34), (127, 127, 127),
)

FREE = (255, 255, 255)
OCCUPIED = (40, 40, 46)
UNKNOWN = (190, 190, 196)
INFLATED = (255, 222, 200)


@dataclass(frozen=True)
class Polyline:
    """A path or trajectory: K points, drawn as connected segments.

    Attributes
    ----------
    points : sequence of (float, float)
        World (x, y) [m] (or cells with ``frame="cell"``), in order.
    color : colour, optional
        RGB(A) tuple or a Pillow colour name; default: the next `PALETTE` colour.
    width : float
        Line width [px].
    label : str
        Shown in the legend when not empty.
    dots : bool
        Also draw a small dot at every vertex (waypoints).
    """

    points: Sequence[Sequence[float]]
    color: Color | None = None
    width: float = 2.0
    label: str = ""
    dots: bool = False


@dataclass(frozen=True)
class Disc:
    """A disc of radius ``radius`` [m] around ``center`` (robots, moving obstacles).

    Attributes
    ----------
    center : (float, float)
        World (x, y) [m].
    radius : float
        Radius [m] (cells with ``frame="cell"``); drawn at least 2 px wide.
    color : colour
        Fill colour; ``outline`` draws the rim.
    outline : colour, optional
    label : str
        Written next to the disc when not empty.
    """

    center: Sequence[float]
    radius: float
    color: Color = (255, 127, 14)
    outline: Color | None = (0, 0, 0)
    label: str = ""


MarkerKind = Literal["start", "goal", "cross", "dot", "square", "diamond"]


@dataclass(frozen=True)
class Marker:
    """A symbol at a point: start (green circle), goal (red square), cross, dot, square, diamond.

    Attributes
    ----------
    point : (float, float)
        World (x, y) [m].
    kind : str
        One of "start", "goal", "cross", "dot", "square", "diamond".
    color : colour, optional
        Default: green for start, red for goal, black otherwise.
    size : float
        Half-size of the symbol [px].
    label : str
        Written next to the symbol when not empty.
    """

    point: Sequence[float]
    kind: MarkerKind = "dot"
    color: Color | None = None
    size: float = 6.0
    label: str = ""


def _auto_scale(grid: OccupancyGrid, max_side: int) -> float:
    side = max(grid.width, grid.height)
    if side >= max_side:
        return max_side / side
    return float(max(1, min(16, max_side // side)))


def _map_image(grid: OccupancyGrid, scale: float, inflate: float, allow_unknown: bool) -> Image.Image:
    rgb = np.empty((*grid.shape, 3), np.uint8)
    rgb[:] = FREE
    if inflate > 0:
        rgb[grid.inflated(inflate, allow_unknown=allow_unknown)] = INFLATED
    if grid.unknown is not None:
        rgb[grid.unknown] = UNKNOWN
    rgb[grid.occupied] = OCCUPIED
    rgb = rgb[::-1]  # row 0 of the image is the highest y
    if scale < 1:
        # keep thin walls visible: a block is dark if any of its cells is occupied
        k = math.ceil(1 / scale)
        h, w = grid.shape
        hp, wp = -(-h // k) * k, -(-w // k) * k
        pad = np.full((hp, wp, 3), 255, np.uint8)
        pad[:h, :w] = rgb
        rgb = pad.reshape(hp // k, k, wp // k, k, 3).min(axis=(1, 3))
        return Image.fromarray(rgb, "RGB").convert("RGBA")
    img = Image.fromarray(np.ascontiguousarray(rgb), "RGB")
    size = (round(grid.width * scale), round(grid.height * scale))
    return img.resize(size, Image.NEAREST).convert("RGBA")


def render_image(
    grid: OccupancyGrid,
    *,
    paths: Sequence[Polyline | Sequence[Sequence[float]]] = (),
    trajectories: Sequence[Polyline | Sequence[Sequence[float]]] = (),
    discs: Sequence[Disc] = (),
    markers: Sequence[Marker] = (),
    points: Sequence[Sequence[float]] = (),
    frame: Literal["world", "cell"] = "world",
    scale: float | None = None,
    max_side: int = 1024,
    inflate: float = 0.0,
    allow_unknown: bool = False,
    title: str = "",
    legend: bool = True,
) -> Image.Image:
    """Draw ``grid`` and everything on it; returns an RGB Pillow image.

    Parameters
    ----------
    grid : OccupancyGrid
        Free cells white, occupied dark, unknown grey.
    paths : sequence of Polyline or of point sequences
        Drawn last-but-markers, 2 px wide by default (plain point sequences get
        the next palette colour; the first path 1.5 px, later ones 3 px with
        dots, so ``paths=[raw, pruned]`` reads well as it is).
    trajectories : sequence of Polyline or of point sequences
        Drawn first, 1 px wide by default: where robots and obstacles went.
    discs : sequence of Disc
        Robots and obstacles, drawn over the lines.
    markers : sequence of Marker
        Start, goal, anchors, closest approach...
    points : sequence of (float, float)
        Shorthand: the first is drawn as a start marker, the last as a goal,
        any between as dots.
    frame : {"world", "cell"}
        Frame of every coordinate and radius: world metres (default) or cells.
    scale : float, optional
        Pixels per cell. Default: the largest integer (at most 16) that keeps
        the longer side within ``max_side``; below 1 for larger maps.
    max_side : int
        Longest side [px] when ``scale`` is not given.
    inflate : float
        Shade the cells within this robot radius [m] of an obstacle.
    allow_unknown : bool
        Passed to the inflation.
    title : str
        Written at the top left.
    legend : bool
        List the labelled polylines at the top right.

    Returns
    -------
    PIL.Image.Image
        RGB, size ``(round(width * scale), round(height * scale))``.
    """
    if frame not in ("world", "cell"):
        raise ValueError(f"frame must be 'world' or 'cell', got {frame!r}")
    if scale is None:
        scale = _auto_scale(grid, int(max_side))
    scale = float(scale)
    if not math.isfinite(scale) or scale <= 0:
        raise ValueError(f"scale must be a positive number of pixels per cell, got {scale!r}")
    img = _map_image(grid, scale, inflate, allow_unknown)
    scale = img.width / grid.width  # the effective scale after block reduction
    H = img.height
    res = grid.resolution
    ox, oy = grid.origin
    if frame == "world":
        def px(p) -> tuple[float, float]:
            return ((p[0] - ox) / res * scale, H - (p[1] - oy) / res * scale)
        per_unit = scale / res
    else:
        def px(p) -> tuple[float, float]:
            return ((p[0] + 0.5) * scale, H - (p[1] + 0.5) * scale)
        per_unit = scale

    overlay = Image.new("RGBA", img.size, (0, 0, 0, 0))
    draw = ImageDraw.Draw(overlay)
    font = ImageFont.load_default()
    colors = iter(PALETTE * 1000)
    legend_items: list[tuple[str, Color]] = []

    def as_polyline(obj, default_width: float, default_dots: bool) -> Polyline:
        if isinstance(obj, Polyline):
            return obj if obj.color is not None else Polyline(obj.points, next(colors), obj.width, obj.label,
                                                              obj.dots)
        return Polyline(obj, next(colors), default_width, "", default_dots)

    def polyline(line: Polyline) -> None:
        pts = [px(p) for p in np.asarray(line.points, dtype=float).reshape(-1, 2)]
        if not pts:
            return
        w = max(1, round(line.width))
        if len(pts) > 1:
            draw.line(pts, fill=line.color, width=w, joint="curve")
        if line.dots or len(pts) == 1:
            r = max(1.5, line.width * 1.2)
            for x, y in pts:
                draw.ellipse((x - r, y - r, x + r, y + r), fill=line.color)
        if line.label:
            legend_items.append((line.label, line.color))

    for t in trajectories:
        polyline(as_polyline(t, 1.0, False))
    for k, p in enumerate(paths):
        polyline(as_polyline(p, 1.5 if k == 0 and len(paths) > 1 else 3.0, k > 0))
    for d in discs:
        x, y = px(d.center)
        r = max(2.0, d.radius * per_unit)
        draw.ellipse((x - r, y - r, x + r, y + r), fill=d.color, outline=d.outline)
        if d.label:
            draw.text((x + r + 2, y - r - 2), d.label, fill=(0, 0, 0), font=font)
    marks = list(markers)
    if len(points):
        pts = list(points)
        marks.append(Marker(pts[0], "start"))
        marks += [Marker(p, "dot") for p in pts[1:-1]]
        if len(pts) > 1:
            marks.append(Marker(pts[-1], "goal"))
    for m in marks:
        x, y = px(m.point)
        s = m.size
        color = m.color or {"start": (0, 170, 0), "goal": (220, 0, 0)}.get(m.kind, (0, 0, 0))
        if m.kind == "start":
            draw.ellipse((x - s, y - s, x + s, y + s), fill=color, outline=(0, 0, 0))
        elif m.kind in ("goal", "square"):
            draw.rectangle((x - s, y - s, x + s, y + s), fill=color, outline=(0, 0, 0))
        elif m.kind == "cross":
            draw.line((x - s, y - s, x + s, y + s), fill=color, width=2)
            draw.line((x - s, y + s, x + s, y - s), fill=color, width=2)
        elif m.kind == "diamond":
            draw.polygon([(x, y - s), (x + s, y), (x, y + s), (x - s, y)], fill=color, outline=(0, 0, 0))
        elif m.kind == "dot":
            r = s / 2
            draw.ellipse((x - r, y - r, x + r, y + r), fill=color)
        else:
            raise ValueError(f"unknown marker kind {m.kind!r}")
        if m.label:
            draw.text((x + s + 2, y - s - 2), m.label, fill=(0, 0, 0), font=font)
    if title:
        draw.rectangle((0, 0, draw.textlength(title, font=font) + 8, 14), fill=(255, 255, 255, 210))
        draw.text((4, 2), title, fill=(0, 0, 0), font=font)
    if legend and legend_items:
        wmax = max(draw.textlength(t, font=font) for t, _ in legend_items)
        x0 = img.width - wmax - 30
        draw.rectangle((x0 - 4, 0, img.width, 14 * len(legend_items) + 4), fill=(255, 255, 255, 210))
        for k, (text, color) in enumerate(legend_items):
            y = 4 + 14 * k
            draw.line((x0, y + 5, x0 + 18, y + 5), fill=color, width=3)
            draw.text((x0 + 22, y), text, fill=(0, 0, 0), font=font)
    return Image.alpha_composite(img, overlay).convert("RGB")


def render_map(
    grid: OccupancyGrid,
    *,
    paths: Sequence[Polyline | Sequence[Sequence[float]]] = (),
    trajectories: Sequence[Polyline | Sequence[Sequence[float]]] = (),
    discs: Sequence[Disc] = (),
    markers: Sequence[Marker] = (),
    points: Sequence[Sequence[float]] = (),
    frame: Literal["world", "cell"] = "world",
    scale: float | None = None,
    max_side: int = 1024,
    inflate: float = 0.0,
    allow_unknown: bool = False,
    title: str = "",
    legend: bool = True,
) -> bytes:
    """`render_image` encoded as PNG bytes (the same arguments).

    >>> import numpy as np
    >>> from planning import OccupancyGrid
    >>> g = OccupancyGrid(np.zeros((3, 4), bool))
    >>> img = Image.open(io.BytesIO(render_map(g, paths=[[(0, 0), (3, 2)]], frame="cell", scale=5)))
    >>> img.size, img.getpixel((0, 0))
    ((20, 15), (255, 255, 255))
    """
    kwargs = dict(paths=paths, trajectories=trajectories, discs=discs, markers=markers, points=points,
                  frame=frame, scale=scale, max_side=max_side, inflate=inflate, allow_unknown=allow_unknown,
                  title=title, legend=legend)
    buf = io.BytesIO()
    render_image(grid, **kwargs).save(buf, "PNG", optimize=False, compress_level=6)
    return buf.getvalue()
