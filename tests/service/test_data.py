"""The bundled warehouse map: found as package data, equal to its generator's output, usable."""

from __future__ import annotations

import pytest
from _oracle import inflated, shortest_length

from planning import MapNotFound, load_map, plan
from service import data
from service.data.make_warehouse import warehouse


def test_bundled_files_are_what_the_generator_makes():
    g = load_map(data.path("warehouse"))
    assert (g.width, g.height, g.resolution, g.origin) == (400, 250, 0.1, (0.0, 0.0))
    assert g.digest() == warehouse().digest()
    assert data.path("warehouse.pgm").stat().st_size < 200_000


def test_aisles_connect_the_corners_for_a_robot():
    g = load_map(data.path("warehouse"))
    res = plan(g, (1.0, 1.0), (38.5, 23.5), "world", 0.3)
    # pinned, and equal to scipy's Dijkstra on the grid inflated by 3 cells (0.3 m at 0.1 m)
    ref = shortest_length(inflated(g.blocked(), 0.3, g.resolution), (10, 10), (385, 235)) * g.resolution
    assert ref == pytest.approx(50.568838354207, abs=1e-9)
    assert res.ok and res.length == pytest.approx(ref, abs=1e-9)
    # every aisle between two rack rows is open end to end (x from 3 m to 34 m at the aisle's middle)
    for y in (5.45, 8.95, 12.45, 15.95, 19.45):
        assert plan(g, (3.0, y), (34.0, y), "world", 0.3).length == pytest.approx(31.0, abs=0.15)


def test_unknown_bundled_name():
    assert data.names() == ["warehouse"]
    with pytest.raises(MapNotFound, match="no bundled map 'office' \\(bundled: warehouse\\)"):
        data.path("office")
