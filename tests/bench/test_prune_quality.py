"""`lodestar bench prune`: the invariants its figures rest on, and README Tables 1-2 pinned on a fast subset.

The README's figures come from ``lodestar bench prune`` (seed 0: 50 scenarios per
MovingAI map, 12 random maps x 20 queries). `_readme_subset` replays exactly
that run's seeded draws (the same generator, consumed in the same order as
`bench.prune_quality.run`) but measures only den312d and the 12 random maps,
the part that runs in seconds; it pins the random-map columns, the any-angle
ratio column (measured on exactly those maps) and den312d's greedy row, each
within half a unit of the README's last digit. The all-maps columns also need
Berlin, arena2, maze512 and random512 (about 15 s more) and are not pinned here.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bench.prune_quality import PAPER, measure, random_map, random_queries, run
from planning import load_map
from planning.movingai import load_scenarios
from planning.prune import PRUNE_METHODS

DATA = Path(__file__).resolve().parents[1] / "data" / "movingai"
DEN = str(DATA / "den312d.map")

#: README "The paper's Tables 1 and 2": method -> (random maps: length -%, turns -%, pruned / any-angle)
README_RANDOM = {"greedy": (3.4, 34.6, 1.047), "farthest": (5.2, 50.8, 1.028), "shortest": (7.3, 50.5, 1.007)}
#: README: "Greedy per map: ... den312d 4.0 % / 53.4 %"
README_DEN_GREEDY = (4.0, 53.4)


def test_small_run_measures_every_method_on_the_same_queries():
    result = run(maps=[DEN], per_map=3, random_maps=1, per_random_map=3, seed=1)
    rows = result["rows"]
    assert {r["method"] for r in rows} == {"greedy", "farthest", "shortest"}
    for r in rows:
        assert r["astar_mismatches"] == 0  # A* reproduced the scenario file's optimal lengths
        assert r["length_reduction_pct"] >= 0  # pruning never lengthens a path
        assert r["ratio_to_anyangle"] >= 1 - 1e-9  # nothing beats the exact optimum
        assert r["queries"] == 3
    by = {(r["map"], r["method"]): r for r in rows}
    for name in {r["map"] for r in rows}:
        assert by[name, "shortest"]["ratio_to_anyangle"] <= by[name, "greedy"]["ratio_to_anyangle"] + 1e-9
        # the raw path's turns are the same for every method: they prune the same A* path
        assert len({by[name, m]["raw_turns"] for m in PRUNE_METHODS}) == 1
    assert set(result["summary"]) == set(PRUNE_METHODS) and result["config"]["seed"] == 1
    assert result["paper"] is PAPER  # the seed paper's figures are reported next to ours, not recomputed


def _readme_subset() -> list[dict]:
    rng = np.random.default_rng(0)
    rows: list[dict] = []
    for mp in sorted(str(p) for p in DATA.glob("*.map")):
        scen = [s for s in load_scenarios(mp + ".scen") if s.optimal > 0]
        pick = sorted(rng.choice(len(scen), min(50, len(scen)), replace=False).tolist())
        if Path(mp).name == "den312d.map":
            chosen = [scen[k] for k in pick]
            rows += measure("den312d", load_map(mp), [(s.start, s.goal) for s in chosen], list(PRUNE_METHODS),
                            6000, [s.optimal for s in chosen])
    for k in range(12):
        grid, density = random_map(rng)
        rows += measure(f"random-{k}-{round(100 * density)}%", grid, random_queries(grid, 20, rng),
                        list(PRUNE_METHODS), 6000)
    return rows


@pytest.fixture(scope="module")
def readme_rows() -> list[dict]:
    return _readme_subset()


@pytest.mark.parametrize("method", list(PRUNE_METHODS))
def test_readme_tables_1_2_random_maps_and_anyangle_ratio(readme_rows, method):
    mine = [r for r in readme_rows if r["method"] == method]
    rnd = [r for r in mine if r["map"].startswith("random-")]
    assert len(rnd) == 12 and all(r["queries"] == 20 for r in rnd)
    assert all(r["astar_mismatches"] == 0 for r in mine)
    length, turns, ratio = README_RANDOM[method]
    assert np.mean([r["length_reduction_pct"] for r in rnd]) == pytest.approx(length, abs=0.05)
    assert np.mean([r["turn_reduction_pct"] for r in rnd]) == pytest.approx(turns, abs=0.05)
    ratios = [r["ratio_to_anyangle"] for r in mine if r["ratio_to_anyangle"] is not None]
    assert len(ratios) == 13  # den312d and the 12 random maps
    assert np.mean(ratios) == pytest.approx(ratio, abs=0.0005)


def test_readme_den312d_greedy_row(readme_rows):
    (den,) = [r for r in readme_rows if r["map"] == "den312d" and r["method"] == "greedy"]
    assert den["queries"] == 50 and den["astar_mismatches"] == 0
    got = (den["length_reduction_pct"], den["turn_reduction_pct"])
    assert got == pytest.approx(README_DEN_GREEDY, abs=0.05)

