"""MovingAI scenario parsing, and A* against the benchmark's optimal lengths."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from _gridgraph import assert_legal_path, steps_length

from planning import InvalidRequest, load_map, plan, prepare
from planning.movingai import Scenario, hardest, load_scenarios, parse_scenarios

DATA = Path(__file__).resolve().parents[1] / "data" / "movingai"

# (map, how many scenarios at most, spread evenly over the file)
MAPS = [("den312d", None), ("arena2", None), ("Berlin_0_256", None),
        ("maze512-1-0", 300), ("random512-10-0", 300)]


def spread(scen: list[Scenario], n: int | None) -> list[Scenario]:
    if n is None or len(scen) <= n:
        return scen
    return [scen[k] for k in np.linspace(0, len(scen) - 1, n).round().astype(int)]


def test_parse_fields_and_order():
    text = "version 1\r\n3\tx.map\t7\t5\t1\t2\t6\t4\t5.82842712\r\n0\tx.map\t7\t5\t0\t0\t0\t0\t0\r\n"
    s = parse_scenarios(text)
    assert s == [Scenario(0, 3, "x.map", 7, 5, (1, 2), (6, 4), 5.82842712),
                 Scenario(1, 0, "x.map", 7, 5, (0, 0), (0, 0), 0.0)]


def test_load_counts_match_the_data_readme():
    assert len(load_scenarios(DATA / "den312d.map.scen")) == 290
    assert len(load_scenarios(DATA / "maze512-1-0.map.scen")) == 12120


@pytest.mark.parametrize("text, words", [
    ("", "empty"),
    ("0\tm\t1\t1\t0\t0\t0\t0\t0\n", "version"),
    ("version 1\n0\tm\t1\t1\t0\t0\t0\t0\n", "line 2 has 8 fields"),
    ("version 1\n0\tm\t1\t1\tx\t0\t0\t0\t0\n", "bad number"),
    ("version 1\n0\tm\t1\t1\t0\t0\t0\t0\t-1\n", "optimal length"),
])
def test_malformed_files_name_the_problem(text, words):
    with pytest.raises(InvalidRequest, match=words):
        parse_scenarios(text)


def test_missing_file_is_invalid_request(tmp_path):
    with pytest.raises(InvalidRequest, match="cannot read"):
        load_scenarios(tmp_path / "nope.map.scen")


def test_hardest_takes_the_longest_first():
    scen = load_scenarios(DATA / "maze512-1-0.map.scen")
    top = hardest(scen, 20)
    assert len(top) == 20
    assert [s.optimal for s in top] == sorted((s.optimal for s in scen), reverse=True)[:20]


@pytest.mark.parametrize("name, n", MAPS)
def test_lengths_match_the_benchmark(name, n):
    grid = load_map(DATA / f"{name}.map")
    scen = spread(load_scenarios(DATA / f"{name}.map.scen"), n)
    bad = []
    for s in scen:
        r = plan(grid, s.start, s.goal)
        # the reported length and the path's own step lengths both equal the benchmark's optimum
        own = steps_length(r.path) if r.path else None
        if r.status != "OK" or abs(r.length - s.optimal) > 1e-6 or abs(own - s.optimal) > 1e-6:
            bad.append((s.index, r.status, r.length, own, s.optimal))
        else:
            assert_legal_path(grid.occupied, r.path, s.start, s.goal)
    assert not bad, f"{len(bad)} of {len(scen)} scenarios differ, first: {bad[:3]}"


@pytest.mark.parametrize("name", ["arena2", "maze512-1-0", "random512-10-0"])
def test_landmarks_keep_lengths_exact(name):
    grid = load_map(DATA / f"{name}.map")
    prepare(grid)
    scen = hardest(load_scenarios(DATA / f"{name}.map.scen"), 40) + spread(
        load_scenarios(DATA / f"{name}.map.scen"), 60)
    for s in scen:
        r = plan(grid, s.start, s.goal, heuristic="octile")
        assert r.status == "OK" and abs(r.length - s.optimal) <= 1e-6, (s, r.status, r.length)
        assert abs(steps_length(r.path) - s.optimal) <= 1e-6, (s, steps_length(r.path))
        assert_legal_path(grid.occupied, r.path, s.start, s.goal)


def test_plain_astar_matches_too():
    grid = load_map(DATA / "den312d.map")
    for s in load_scenarios(DATA / "den312d.map.scen"):
        r = plan(grid, s.start, s.goal, method="astar")
        assert abs(r.length - s.optimal) <= 1e-6, s
        assert abs(steps_length(r.path) - s.optimal) <= 1e-6, s


def test_bench_movingai_json_and_errors(tmp_path, capsys):
    import json

    from bench import movingai as bench_movingai

    out = tmp_path / "r.json"
    assert bench_movingai.main([str(DATA / "den312d.map"), "--limit", "5", "--json", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["map"] == "den312d.map" and len(d["results"]) == 5
    assert set(d["results"][0]) == {"index", "start", "goal", "length", "optimal", "ms"}
    top = hardest(load_scenarios(DATA / "den312d.map.scen"), 5)
    assert [r["index"] for r in d["results"]] == [s.index for s in top]
    assert d["summary"]["count"] == 5 and d["summary"]["mismatches"] == 0
    capsys.readouterr()
    assert bench_movingai.main([str(tmp_path / "missing.map")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not found" in err[0]
