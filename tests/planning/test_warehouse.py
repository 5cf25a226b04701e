"""Seeded warehouse maps (`planning.warehouse`): deterministic, the aisles as asked, the bundled map kept."""

from __future__ import annotations

import numpy as np
import pytest

from planning.errors import InvalidRequest
from planning.maps import load_map
from planning.warehouse import generate_warehouse
from service.data import path as bundled_path
from service.data.make_warehouse import warehouse


def test_the_bundled_map_is_what_its_generator_builds():
    shipped = load_map(bundled_path("warehouse"))
    assert (warehouse().occupied == shipped.occupied).all()


@pytest.mark.parametrize("aisle", [2.0, 2.5, 3.2])
def test_rack_aisles_have_the_width_asked_and_seeds_repeat(aisle):
    a, b = generate_warehouse(7, aisle_width=aisle), generate_warehouse(7, aisle_width=aisle)
    assert (a.grid.occupied == b.grid.occupied).all() and a.boxes == b.boxes
    assert not (generate_warehouse(8, aisle_width=aisle).grid.occupied == a.grid.occupied).all()
    g = a.grid
    for y in a.aisle_y[1:-1]:  # rack aisles: free across their width, racks on both sides
        j = int(y / g.resolution)
        col = g.occupied[:, int(a.cross_x[0] / g.resolution) + 40]  # a column through the first rack block
        lo = hi = j
        while not col[lo - 1]:
            lo -= 1
        while not col[hi + 1]:
            hi += 1
        assert (hi - lo + 1) * g.resolution == pytest.approx(aisle, abs=g.resolution)
    # every cross aisle and the end aisle are free from the bottom main aisle to the top one
    for x in a.cross_x:
        i = int(x / g.resolution)
        j0, j1 = int(a.aisle_y[0] / g.resolution), int(a.aisle_y[-1] / g.resolution)
        assert not g.occupied[j0:j1, i].any()
    assert len(a.lanes) == len(a.cross_x)


def test_the_free_space_is_one_region():
    w = generate_warehouse(4)
    labels = w.grid.components(0.3)
    assert len(np.unique(labels[labels > 0])) == 1


def test_bad_sizes_are_named():
    with pytest.raises(InvalidRequest, match="height"):
        generate_warehouse(1, height=4.0)
    with pytest.raises(InvalidRequest, match="aisle_width"):
        generate_warehouse(1, aisle_width=-1)
