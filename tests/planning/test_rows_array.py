"""`planning.control.batch.rows_array`: the per-tick rows -> array conversion is exactly numpy's."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planning.control.batch import rows_array


def _numpy(rows, width):
    return np.asarray(list(rows), float).reshape(len(rows), width)


def test_rows_array_equals_numpy_bit_for_bit():
    rng = np.random.default_rng(5)
    for n in (1, 2, 7, 500):
        vals = rng.normal(0, 1e3, (n, 5)) * 10.0 ** rng.integers(-300, 300, (n, 5))
        vals[0, :3] = [math.nan, math.inf, -0.0]
        lists = vals.tolist()
        for rows in (lists, [tuple(r) for r in lists], [[int(x) if k == 2 else x for k, x in enumerate(r)]
                                                          for r in np.round(vals).tolist()]):
            got = rows_array(rows, 5)
            want = _numpy(rows, 5)
            assert got.dtype == np.float64 and got.shape == (n, 5) and got.flags.writeable
            assert got.tobytes() == want.tobytes()
        mixed = [*lists[:-1], np.asarray(lists[-1])]  # a row that is an array
        assert rows_array(mixed, 5).tobytes() == _numpy(mixed, 5).tobytes()
        assert rows_array(iter(lists), 5).tobytes() == _numpy(lists, 5).tobytes()
        arrays = list(vals)
        assert rows_array(arrays, 5).tobytes() == _numpy(arrays, 5).tobytes()


def test_what_struct_cannot_pack_goes_numpys_way():
    rows = [[1.0, 2.0, 3.0, 4.0, None], [1.0, 2.0, 3.0, 4.0, 5.0]]  # numpy reads None as nan
    assert rows_array(rows, 5).tobytes() == _numpy(rows, 5).tobytes()


@pytest.mark.parametrize("rows", [[[1.0, 2.0, 3.0, 4.0], [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]],
                                  [[1.0, 2.0, "x", 4.0, 5.0]]])
def test_rows_array_refuses_what_numpy_refuses(rows):
    with pytest.raises((ValueError, TypeError)):
        _numpy(rows, 5)
    with pytest.raises((ValueError, TypeError)):
        rows_array(rows, 5)
