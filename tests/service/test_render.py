"""service.render: world metres to pixels (north up), scale, frames, and every drawable kind."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from planning import OccupancyGrid
from service.render import Disc, Marker, Polyline, render_image, render_map


def test_north_up_and_cell_colours():
    occ = np.zeros((4, 6), bool)
    occ[3, 0] = True  # highest row, first column: the top-left of the picture
    unk = np.zeros((4, 6), bool)
    unk[0, 5] = True  # lowest row, last column: bottom-right
    img = render_image(OccupancyGrid(occ, 0.5, (10.0, 20.0), unk), scale=10)
    assert img.size == (60, 40)
    px = np.asarray(img)
    assert px[5, 5].max() < 80                        # occupied: dark
    assert tuple(px[35, 55]) == (190, 190, 196)       # unknown: grey
    assert tuple(px[35, 5]) == (255, 255, 255)        # free: white


def test_world_and_cell_frames_put_a_disc_at_the_same_place():
    g = OccupancyGrid(np.zeros((10, 20), bool), resolution=0.5, origin=(-5.0, 2.0))
    red = (255, 0, 0)
    # cell (3, 7) has its centre at x = -5 + 3.5 * 0.5 = -3.25, y = 2 + 7.5 * 0.5 = 5.75
    a = np.asarray(render_image(g, scale=8, discs=[Disc((-3.25, 5.75), 0.5, red, None)]))
    b = np.asarray(render_image(g, scale=8, frame="cell", discs=[Disc((3, 7), 1.0, red, None)]))
    assert (a == b).all()
    ys, xs = np.nonzero((a == red).all(axis=2))
    # pixel centre: x = 3.5 * 8 = 28, y = 80 - 7.5 * 8 = 20 (row 0 is the highest y)
    assert abs(xs.mean() - 28) < 1 and abs(ys.mean() - 20) < 1
    assert 15 <= xs.max() - xs.min() <= 17  # radius 0.5 m = 1 cell = 8 px: 16 px across


def test_automatic_scale_and_large_maps_shrink_without_losing_walls():
    g = OccupancyGrid(np.zeros((50, 100), bool))
    assert render_image(g).size == (1000, 500)          # 10 px per cell keeps 100 cells within 1024
    assert render_image(g, max_side=300).size == (300, 150)
    occ = np.zeros((3000, 2000), bool)
    occ[:, 1001] = True  # a one-cell wall
    img = render_image(OccupancyGrid(occ), max_side=1000)
    assert max(img.size) <= 1000
    px = np.asarray(img)
    assert (px[:, :, 0] < 80).any(axis=0).sum() >= 1   # the wall survives the reduction


def test_paths_trajectories_markers_and_png_bytes():
    g = OccupancyGrid(np.zeros((20, 30), bool), resolution=0.1)
    png = render_map(
        g, scale=10, title="t",
        trajectories=[[(0.2, 0.2), (2.8, 0.2)]],
        paths=[Polyline([(0.2, 1.0), (2.8, 1.0)], (0, 0, 255), 3, "plan", dots=True)],
        discs=[Disc((1.5, 1.5), 0.2, (0, 200, 0), label="r1")],
        markers=[Marker((0.5, 1.8), "cross"), Marker((1.0, 1.8), "diamond", label="a"),
                 Marker((2.0, 1.8), "square")],
        points=[(0.3, 0.5), (1.5, 0.5), (2.7, 0.5)])
    img = Image.open(io.BytesIO(png))
    assert img.format == "PNG" and img.size == (300, 200)
    px = np.asarray(img.convert("RGB"))
    assert (px[180, 40:260] != 255).any(axis=1).all()          # the trajectory: y = 0.2 m is row 180
    assert ((px == (0, 0, 255)).all(axis=2)).sum() > 100       # the blue path
    assert ((px == (0, 170, 0)).all(axis=2)).sum() > 20        # start marker of `points`
    assert ((px == (220, 0, 0)).all(axis=2)).sum() > 20        # goal marker


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"frame": "pixel"}, "frame must be 'world' or 'cell'"),
    ({"scale": 0}, "scale must be a positive number"),
    ({"markers": [Marker((0, 0), "star")]}, "unknown marker kind 'star'"),
])
def test_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        render_image(OccupancyGrid(np.zeros((2, 2), bool)), **kwargs)
