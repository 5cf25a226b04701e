"""`lodestar bench prune` on a tiny configuration: the invariants its figures rest on."""

from __future__ import annotations

from pathlib import Path

from bench.prune_quality import run

DEN = str(Path(__file__).resolve().parents[1] / "data" / "movingai" / "den312d.map")


def test_small_run_measures_every_method_on_the_same_queries():
    result = run(maps=[DEN], per_map=3, random_maps=1, per_random_map=3, seed=1)
    rows = result["rows"]
    assert {r["method"] for r in rows} == {"greedy", "farthest", "shortest"}
    for r in rows:
        assert r["astar_mismatches"] == 0  # A* reproduced the scenario file's optimal lengths
        assert r["length_reduction_pct"] >= 0  # pruning never lengthens a path
        assert r["ratio_to_anyangle"] >= 1 - 1e-9  # nothing beats the exact optimum
    by = {(r["map"], r["method"]): r for r in rows}
    for name in {r["map"] for r in rows}:
        assert by[name, "shortest"]["ratio_to_anyangle"] <= by[name, "greedy"]["ratio_to_anyangle"] + 1e-9
    assert result["paper"] == {"length_reduction_pct": 5.4, "turn_reduction_pct": 33.3}
