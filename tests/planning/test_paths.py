"""Path metrics: length and turns (docs/architecture.md section 3)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planning import path_length, path_turns


@pytest.mark.parametrize(("path", "turns"), [
    ([], 0),
    ([(0, 0)], 0),
    ([(0, 0), (5, 5)], 0),
    ([(0, 0), (1, 0), (2, 0), (3, 0)], 0),           # collinear waypoints are not turns
    ([(0, 0), (1, 0), (1, 1)], 1),
    ([(0, 0), (1, 1), (2, 1), (3, 2)], 2),
    ([(0, 0), (1, 0), (0, 0)], 1),                   # a reversal is one turn
    ([(0, 0), (1, 0), (1, 0), (2, 0)], 0),           # repeated points have no direction
    ([(0, 0), (2, 1), (4, 2), (6, 3)], 0),
    ([(0, 0), (2, 1), (4, 2), (6, 4)], 1),
    ([(0.0, 0.0), (1.0, 0.0), (2.0, 1e-6)], 1),      # a tiny but real bend counts
])
def test_path_turns(path, turns):
    assert path_turns(path) == turns


def test_path_turns_accepts_world_arrays():
    p = np.array([[0.0, 0.0], [0.5, 0.5], [1.0, 0.5], [1.5, 0.5]])
    assert path_turns(p) == 1


def test_path_length():
    assert path_length([]) == 0.0
    assert path_length([(3, 3)]) == 0.0
    assert path_length([(0, 0), (3, 4), (3, 5)]) == 6.0
    assert path_length([(0, 0), (1, 1)], scale=0.05) == pytest.approx(0.05 * math.sqrt(2), abs=1e-15)


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match="sequence of \\(x, y\\) points"):
        path_length([(0, 0, 0), (1, 1, 1)])
    with pytest.raises(ValueError, match="sequence of \\(x, y\\) points"):
        path_turns([1, 2, 3])
