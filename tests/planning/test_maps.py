"""Map loaders: MovingAI, ROS map_server (Nav2 semantics), bare images, .npy, JSON, and every bad map."""

from __future__ import annotations

import io
import json
import logging
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from planning import (
    InvalidMap,
    InvalidRequest,
    MapTooLarge,
    OccupancyGrid,
    grid_from_json,
    grid_to_json,
    grid_to_ros,
    load_map,
    load_map_bytes,
    parse_movingai,
)

DATA = Path(__file__).resolve().parents[1] / "data" / "movingai"


def png(pixels, mode: str = "L") -> bytes:
    """PNG bytes of a list of rows of pixel values (top row first)."""
    arr = np.asarray(pixels, dtype=np.uint16 if mode == "I;16" else np.uint8)
    buf = io.BytesIO()
    Image.fromarray(arr).save(buf, "PNG")
    return buf.getvalue()


def ros_map(tmp_path: Path, pixels, *, mode_img="L", ext="png", **meta) -> Path:
    """Write a YAML + image pair; ``meta`` overrides the Nav2 defaults."""
    image = tmp_path / f"map.{ext}"
    arr = np.asarray(pixels, dtype=np.uint8)
    Image.fromarray(arr, mode=mode_img).save(image)
    keys = {"image": image.name, "resolution": 0.1, "origin": [0.0, 0.0, 0.0], "negate": 0,
            "occupied_thresh": 0.65, "free_thresh": 0.25, **meta}
    text = "".join(f"{k}: {json.dumps(v)}\n" for k, v in keys.items() if v is not None)
    path = tmp_path / "map.yaml"
    path.write_text(text)
    return path


def states(grid: OccupancyGrid) -> list[str]:
    """Rows (top row = highest y first, as in the image) of 'o' occupied, '.' free, '?' unknown."""
    unknown = grid.unknown if grid.unknown is not None else np.zeros(grid.shape, bool)
    chars = np.where(grid.occupied, "o", np.where(unknown, "?", "."))
    return ["".join(r) for r in chars[::-1]]


# -- ROS map_server, Nav2 semantics ------------------------------------------------------


def test_trinary_thresholds_and_flip(tmp_path):
    # p = (255 - v) / 255: 0 -> 1.0, 89 -> 0.651, 90 -> 0.647, 191 -> 0.251, 192 -> 0.247, 254 -> 0.004
    g = load_map(ros_map(tmp_path, [[0, 89, 90], [191, 192, 254]]))
    assert states(g) == ["oo?", "?.."]
    assert g.occupied[1].tolist() == [True, True, False]  # top image row is the highest y
    assert g.resolution == 0.1


def test_trinary_comparisons_are_strict_as_in_map_io(tmp_path):
    # Nav2 tests occ > occupied_thresh and occ < free_thresh. v = 51 gives p = 0.8 exactly;
    # with thresholds 1 and 0, black (p = 1) and white (p = 0) are both unknown.
    g = load_map(ros_map(tmp_path, [[51, 50, 250]], occupied_thresh=0.8, free_thresh=0.2))
    assert states(g) == ["?o."]
    g = load_map(ros_map(tmp_path, [[0, 255]], occupied_thresh=1.0, free_thresh=0.0))
    assert states(g) == ["??"]


def test_negate_swaps_dark_and_light(tmp_path):
    g = load_map(ros_map(tmp_path, [[0, 255, 128]], negate=1))
    assert states(g) == [".o?"]


def test_scale_mode_between_thresholds_is_free_and_at_occupied_thresh_occupied(tmp_path):
    # scale maps p in [free, occupied] to rint(0..100); costmap_2d's static layer makes 100 lethal,
    # the rest free. v = 128: p = 0.498 -> 62 -> free (trinary: unknown); v = 51 with
    # occupied_thresh 0.8: p = 0.8 -> 100 -> occupied (trinary: unknown).
    assert states(load_map(ros_map(tmp_path, [[128, 0, 255]], mode="scale"))) == [".o."]
    assert states(load_map(ros_map(tmp_path, [[128, 0, 255]]))) == ["?o."]
    assert states(load_map(ros_map(tmp_path, [[51]], mode="scale", occupied_thresh=0.8))) == ["o"]
    assert states(load_map(ros_map(tmp_path, [[51]], occupied_thresh=0.8))) == ["?"]


def test_scale_mode_not_fully_opaque_is_unknown(tmp_path):
    px = [[(0, 0, 0, 255), (0, 0, 0, 254), (255, 255, 255, 0), (255, 255, 255, 255)]]
    g = load_map(ros_map(tmp_path, px, mode_img="RGBA", mode="scale"))
    assert states(g) == ["o??."]


def test_trinary_averages_opacity_with_colours(tmp_path):
    # map_io: shade = mean(R, G, B, opacity). Transparent white: 191.25 -> p = 0.25 -> unknown;
    # transparent black: p = 1 -> occupied; half-transparent white: (765 + 128) / 4 -> p = 0.124 -> free.
    px = [[(255, 255, 255, 0), (0, 0, 0, 0), (255, 255, 255, 128), (255, 255, 255, 255)]]
    g = load_map(ros_map(tmp_path, px, mode_img="RGBA"))
    assert states(g) == ["?o.."]


def test_raw_mode_takes_the_grey_level_as_the_value(tmp_path):
    # raw: value = v; 100 occupied, 0..99 free, > 100 unknown; negate ignored
    for negate in (0, 1):
        g = load_map(ros_map(tmp_path, [[0, 50, 99, 100, 101, 255]], mode="raw", negate=negate))
        assert states(g) == ["...o??"]


def test_colour_pixels_use_the_mean_of_rgb_not_luminance(tmp_path):
    # (255, 0, 0): mean 85 -> p = 0.667 -> occupied; (255, 255, 0): mean 170 -> p = 0.333 -> unknown
    # (luminance would make yellow 226 -> free)
    g = load_map(ros_map(tmp_path, [[(255, 0, 0), (255, 255, 0), (0, 0, 255)]], mode_img="RGB"))
    assert states(g) == ["o?o"]


def test_origin_and_pgm_image(tmp_path):
    g = load_map(ros_map(tmp_path, [[0, 254], [254, 254]], ext="pgm", origin=[-1.5, 2.25, 0.0],
                         resolution=0.05))
    assert g.origin == (-1.5, 2.25) and g.resolution == 0.05
    assert g.world_to_cell(-1.5 + 0.01, 2.25 + 0.05 + 0.01) == (0, 1)
    assert g.occupied[1, 0]


def test_origin_yaw_is_ignored_with_a_warning(tmp_path, caplog):
    with caplog.at_level(logging.WARNING, logger="planning.maps"):
        g = load_map(ros_map(tmp_path, [[0, 254]], origin=[1.0, 2.0, 0.5]))
    assert g.origin == (1.0, 2.0)
    assert "yaw" in caplog.text


def test_sixteen_bit_image(tmp_path):
    p = tmp_path / "deep.png"
    p.write_bytes(png([[0, 65535, 32768]], mode="I;16"))
    assert states(load_map(p)) == ["o.?"]


def test_image_path_absolute_and_overrides(tmp_path):
    yaml_path = ros_map(tmp_path, [[0, 254, 128]])
    other = tmp_path / "sub"
    other.mkdir()
    text = yaml_path.read_text().replace("image: \"map.png\"", f"image: \"{tmp_path / 'map.png'}\"")
    (other / "m.yaml").write_text(text)
    g = load_map(other / "m.yaml", negate=1, resolution=0.5, origin=(3.0, 4.0))
    assert states(g) == [".o?"] and g.resolution == 0.5 and g.origin == (3.0, 4.0)


def test_grid_to_ros_round_trip_keeps_unknown(tmp_path):
    occ = np.array([[True, False, False], [False, False, True]])
    unk = np.array([[False, True, False], [False, False, False]])
    g = OccupancyGrid(occ, 0.2, (1.0, -1.0), unk)
    text, pgm = grid_to_ros(g, "w.pgm")
    (tmp_path / "w.yaml").write_text(text)
    (tmp_path / "w.pgm").write_bytes(pgm)
    back = load_map(tmp_path / "w.yaml")
    assert back.digest() == g.digest()


# -- bare images -----------------------------------------------------------------------


def test_bare_png_dark_is_occupied_and_keywords_set_the_frame(tmp_path):
    p = tmp_path / "plain.png"
    p.write_bytes(png([[0, 255], [255, 128]]))
    g = load_map(p, resolution=0.25, origin=(1.0, 2.0))
    assert states(g) == ["o.", ".?"]
    assert (g.resolution, g.origin) == (0.25, (1.0, 2.0))
    g1 = load_map(p)
    assert (g1.resolution, g1.origin) == (1.0, (0.0, 0.0))


def test_bare_pgm_ascii_p2(tmp_path):
    p = tmp_path / "plain.pgm"
    p.write_text("P2\n3 1\n255\n0 255 10\n")
    assert states(load_map(p)) == ["o.o"]


# -- MovingAI --------------------------------------------------------------------------


def test_movingai_all_terrain_characters():
    g = parse_movingai("type octile\nheight 1\nwidth 8\nmap\n.GS@OTW?\n")
    assert g.occupied[0].tolist() == [False, False, False, True, True, True, True, False]
    assert g.unknown[0].tolist() == [False] * 7 + [True]


def test_movingai_crlf_equals_lf_and_rows_are_not_flipped():
    lf = "type octile\nheight 2\nwidth 3\nmap\n..@\n@..\n"
    a = parse_movingai(lf)
    b = parse_movingai(lf.replace("\n", "\r\n"))
    c = parse_movingai(lf.replace("\n", "\r\n").rstrip())
    assert a.digest() == b.digest() == c.digest()
    assert a.occupied[0, 2] and a.occupied[1, 0]


def test_berlin_crlf_without_final_newline_loads(tmp_path):
    raw = (DATA / "Berlin_0_256.map").read_bytes()
    assert b"\r\n" in raw and not raw.endswith(b"\n")
    g = load_map(DATA / "Berlin_0_256.map")
    assert g.shape == (256, 256)
    lf = tmp_path / "berlin_lf.map"
    lf.write_bytes(raw.replace(b"\r\n", b"\n") + b"\n")
    assert load_map(lf).digest() == g.digest()
    # row j of the file is row j of the grid
    first = raw.split(b"\r\n")[4].decode()
    assert g.occupied[0].tolist() == [ch != "." for ch in first]


def test_movingai_resolution_and_origin_overrides():
    g = load_map(DATA / "den312d.map", resolution=0.1, origin=(-2.0, 3.0))
    assert (g.resolution, g.origin, g.shape) == (0.1, (-2.0, 3.0), (81, 65))


# -- JSON and npy ----------------------------------------------------------------------


def test_json_rows_are_rows_and_round_trip(tmp_path):
    obj = {"resolution": 0.05, "origin": [1, -2], "rows": ["..@", "?.."]}
    g = grid_from_json(obj)
    assert g.occupied[0, 2] and g.unknown[1, 0] and g.origin == (1.0, -2.0)
    assert grid_to_json(g) == {"resolution": 0.05, "origin": [1.0, -2.0], "rows": ["..@", "?.."]}
    p = tmp_path / "m.json"
    p.write_text(json.dumps(obj))
    assert load_map(p).digest() == g.digest()


@pytest.mark.parametrize("dtype", [bool, np.uint8, np.int64])
def test_npy_bool_and_zero_one_integers(tmp_path, dtype):
    arr = np.array([[0, 1, 0], [1, 1, 0]]).astype(dtype)
    p = tmp_path / "m.npy"
    np.save(p, arr)
    g = load_map(p, resolution=0.5)
    assert g.occupied.tolist() == arr.astype(bool).tolist() and g.resolution == 0.5


# -- bytes API (HTTP uploads) ---------------------------------------------------------


def test_load_map_bytes_matches_load_map_for_every_format(tmp_path):
    yaml_path = ros_map(tmp_path, [[0, 254], [128, 254]])
    image = tmp_path / "map.png"
    g = load_map_bytes(image.read_bytes(), "map.png", yaml_text=yaml_path.read_text())
    assert g.digest() == load_map(yaml_path).digest()
    np.save(tmp_path / "m.npy", np.eye(3, dtype=bool))
    (tmp_path / "m.json").write_text('{"rows": [".@", ".."]}')
    for path in (DATA / "den312d.map", image, tmp_path / "m.npy", tmp_path / "m.json"):
        assert load_map_bytes(path.read_bytes(), path.name).digest() == load_map(path).digest()


def test_load_map_bytes_yaml_image_matched_by_base_name(tmp_path):
    yaml_text = ros_map(tmp_path, [[0, 254]]).read_text().replace("map.png", "maps/map.png")
    g = load_map_bytes((tmp_path / "map.png").read_bytes(), "map.png", yaml_text=yaml_text)
    assert states(g) == ["o."]


# -- every bad map: one error naming the problem ---------------------------------------

MOVINGAI_BAD = {
    "no map line": ("type octile\nheight 1\nwidth 1\n.\n", "bad header line 4"),
    "no header": ("..@\n", "bad header line 1"),
    "missing width": ("type octile\nheight 1\nmap\n.\n", "header misses 'width'"),
    "height not a number": ("type octile\nheight x\nwidth 1\nmap\n.\n", "must be integers"),
    "zero height": ("type octile\nheight 0\nwidth 1\nmap\n", "must be positive"),
    "no map keyword at all": ("type octile\nheight 1\nwidth 1\n", "no 'map' line"),
    "row too short": ("type octile\nheight 2\nwidth 3\nmap\n...\n..\n", "row 1 has 2 cells, expected 3"),
    "too few rows": ("type octile\nheight 3\nwidth 1\nmap\n.\n.\n", "height 3 but the map has 2 rows"),
    "unknown character": ("type octile\nheight 1\nwidth 3\nmap\n.X.\n",
                          "unknown map character 'X' in row 0 column 1"),
    "non-ascii character": ("type octile\nheight 1\nwidth 2\nmap\n.é\n", "unknown map character 'é'"),
}


@pytest.mark.parametrize("case", sorted(MOVINGAI_BAD))
def test_movingai_bad(case, tmp_path):
    text, message = MOVINGAI_BAD[case]
    p = tmp_path / "bad.map"
    p.write_text(text, encoding="utf-8")
    with pytest.raises(InvalidMap, match=message):
        load_map(p)


def test_map_file_missing(tmp_path):
    with pytest.raises(InvalidMap, match="not found"):
        load_map(tmp_path / "nope.map")


def test_unknown_extension(tmp_path):
    p = tmp_path / "m.txt"
    p.write_text("x")
    with pytest.raises(InvalidMap, match="unknown map format '.txt'"):
        load_map(p)


def test_yaml_image_missing(tmp_path):
    p = ros_map(tmp_path, [[0]])
    (tmp_path / "map.png").unlink()
    with pytest.raises(InvalidMap, match="image .*map.png' not found"):
        load_map(p)


def test_image_unreadable(tmp_path):
    p = ros_map(tmp_path, [[0]])
    (tmp_path / "map.png").write_bytes(b"not an image at all")
    with pytest.raises(InvalidMap, match="cannot read the image"):
        load_map(p)


def test_bad_yaml(tmp_path):
    p = tmp_path / "m.yaml"
    p.write_text("image: [unclosed\n")
    with pytest.raises(InvalidMap, match="not valid YAML"):
        load_map(p)


def test_yaml_not_a_mapping(tmp_path):
    p = tmp_path / "m.yaml"
    p.write_text("- 1\n- 2\n")
    with pytest.raises(InvalidMap, match="must be a mapping"):
        load_map(p)


@pytest.mark.parametrize("key", ["image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh"])
def test_yaml_missing_key(key, tmp_path):
    with pytest.raises(InvalidMap, match=f"missing key '{key}'"):
        load_map(ros_map(tmp_path, [[0]], **{key: None}))


@pytest.mark.parametrize("origin", [[0, 0], [0, 0, 0, 0], "origin", [0, "a", 0], [0, float("nan"), 0]])
def test_origin_not_three_numbers(origin, tmp_path):
    p = ros_map(tmp_path, [[0]])
    p.write_text(p.read_text().replace("origin: [0.0, 0.0, 0.0]", f"origin: {origin}"))
    with pytest.raises(InvalidMap, match="origin must be three numbers"):
        load_map(p)


@pytest.mark.parametrize(("occ", "free", "message"), [
    (1.5, 0.25, "occupied_thresh must be a number in \\[0, 1\\], got 1.5"),
    (0.65, -0.1, "free_thresh must be a number in \\[0, 1\\], got -0.1"),
    (0.5, 0.5, "free_thresh 0.5 must be below occupied_thresh 0.5"),
    (0.3, 0.6, "free_thresh 0.6 must be below occupied_thresh 0.3"),
])
def test_thresholds(occ, free, message, tmp_path):
    with pytest.raises(InvalidMap, match=message):
        load_map(ros_map(tmp_path, [[0]], occupied_thresh=occ, free_thresh=free))


def test_bad_resolution(tmp_path):
    with pytest.raises(InvalidMap, match="resolution must be a positive number"):
        load_map(ros_map(tmp_path, [[0]], resolution=0))


def test_bad_mode(tmp_path):
    with pytest.raises(InvalidMap, match="mode must be trinary, scale or raw, got 'Trinary'"):
        load_map(ros_map(tmp_path, [[0]], mode="Trinary"))


def test_bad_negate(tmp_path):
    with pytest.raises(InvalidMap, match="negate must be 0 or 1, got 2"):
        load_map(ros_map(tmp_path, [[0]], negate=2))


@pytest.mark.parametrize("fmt", ["map", "png", "npy", "json", "yaml"])
def test_map_larger_than_the_cell_limit(fmt, tmp_path):
    if fmt == "map":
        p = tmp_path / "m.map"
        p.write_text("type octile\nheight 2\nwidth 3\nmap\n...\n...\n")
    elif fmt == "png":
        p = tmp_path / "m.png"
        p.write_bytes(png(np.zeros((2, 3))))
    elif fmt == "npy":
        p = tmp_path / "m.npy"
        np.save(p, np.zeros((2, 3), bool))
    elif fmt == "json":
        p = tmp_path / "m.json"
        p.write_text('{"rows": ["...", "..."]}')
    else:
        p = ros_map(tmp_path, np.zeros((2, 3)))
    with pytest.raises(MapTooLarge, match="map of 3 x 2 = 6 cells exceeds the limit of 5 cells"):
        load_map(p, max_cells=5)
    assert load_map(p, max_cells=6).shape == (2, 3)


def test_json_not_json(tmp_path):
    p = tmp_path / "m.json"
    p.write_text("{rows: }")
    with pytest.raises(InvalidMap, match="not valid JSON"):
        load_map(p)


@pytest.mark.parametrize(("obj", "message"), [
    ([], "must be an object, got list"),
    ({"rows": [".."], "cells": 1}, "unknown key 'cells'"),
    ({"resolution": 1}, "missing key 'rows'"),
    ({"rows": "...."}, "'rows' must be a list of strings"),
    ({"rows": []}, "the map has no rows"),
    ({"rows": ["..", "."]}, "row 1 has 1 cells, expected 2"),
    ({"rows": [".."], "resolution": -1}, "resolution must be a positive number"),
    ({"rows": [".."], "origin": [0]}, "origin must be two or three numbers"),
])
def test_json_bad(obj, message):
    with pytest.raises(InvalidMap, match=message):
        grid_from_json(obj)


@pytest.mark.parametrize(("arr", "message"), [
    (np.zeros((2, 2)), "dtype bool or integer 0/1, got float64"),
    (np.zeros((2, 2, 2), bool), "must be 2-D"),
    (np.array([[0, 2]]), "may hold only 0 and 1, got 2 at row 0 column 1"),
])
def test_npy_bad(arr, message, tmp_path):
    p = tmp_path / "m.npy"
    np.save(p, arr)
    with pytest.raises(InvalidMap, match=message):
        load_map(p)


def test_npy_not_npy(tmp_path):
    p = tmp_path / "m.npy"
    p.write_bytes(b"hello")
    with pytest.raises(InvalidMap, match="not a valid .npy file"):
        load_map(p)


def test_npy_pickles_refused(tmp_path):
    p = tmp_path / "m.npy"
    np.save(p, np.array([[None, 1]], dtype=object), allow_pickle=True)
    with pytest.raises(InvalidMap, match="dtype bool or integer 0/1, got object"):
        load_map(p)


def test_bytes_yaml_names_another_image(tmp_path):
    yaml_text = ros_map(tmp_path, [[0]]).read_text()
    with pytest.raises(InvalidMap, match="image 'map.png' is not the uploaded file 'other.png'"):
        load_map_bytes((tmp_path / "map.png").read_bytes(), "other.png", yaml_text=yaml_text)


def test_bytes_yaml_without_its_image():
    with pytest.raises(InvalidMap, match="needs its image"):
        load_map_bytes(b"image: m.png\n", "m.yaml")


def test_override_that_does_not_apply():
    with pytest.raises(InvalidRequest, match="negate does not apply to MovingAI maps"):
        load_map(DATA / "den312d.map", negate=1)


def test_unknown_override_keyword():
    with pytest.raises(TypeError, match="unknown map override 'resolutoin'"):
        load_map(DATA / "den312d.map", resolutoin=1)


# -- round trips on random grids -------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(h=st.integers(1, 9), w=st.integers(1, 9), seed=st.integers(0, 2**32 - 1),
       res=st.sampled_from([0.05, 0.1, 1.0]), ox=st.floats(-100, 100), oy=st.floats(-100, 100))
def test_ros_json_and_movingai_round_trips(h, w, seed, res, ox, oy):
    rng = np.random.default_rng(seed)
    occ = rng.random((h, w)) < 0.3
    unk = ~occ & (rng.random((h, w)) < 0.2)
    g = OccupancyGrid(occ, res, (ox, oy), unk)
    text, pgm = grid_to_ros(g, "m.pgm")
    assert load_map_bytes(pgm, "m.pgm", yaml_text=text).digest() == g.digest()
    assert grid_from_json(grid_to_json(g)).digest() == g.digest()
    rows = grid_to_json(g)["rows"]
    mai = parse_movingai(f"type octile\r\nheight {h}\r\nwidth {w}\r\nmap\r\n" + "\r\n".join(rows),
                         resolution=res, origin=(ox, oy))
    assert mai.digest() == g.digest()


def test_yaml_numbers_written_without_a_dot_are_numbers(tmp_path):
    # PyYAML (YAML 1.1) reads 1e-3 as a string; Nav2's yaml-cpp reads it as a double
    p = ros_map(tmp_path, [[0, 254]])
    p.write_text(p.read_text().replace("resolution: 0.1", "resolution: 1e-3")
                 .replace("origin: [0.0, 0.0, 0.0]", "origin: [2e1, -1e0, 0]"))
    g = load_map(p)
    assert (g.resolution, g.origin) == (0.001, (20.0, -1.0))
