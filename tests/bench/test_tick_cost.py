"""`lodestar bench controller --tick` (`bench.tick_cost`): one worker's tick driven in process, its figures
and its digests, which are what a bit-identical change is checked with: equal for equal runs, different when
one command differs."""

from __future__ import annotations

import json

from bench.controller_step import main
from bench.tick_cost import fixed_and_per_robot, run_tick


def test_the_tick_harness_measures_and_its_digest_is_reproducible():
    a = run_tick(12, 1, periods=4, peers=6, warmup=2)
    b = run_tick(12, 1, periods=4, peers=6, warmup=2)
    assert a["digest"] == b["digest"]
    assert a["commands"] == 12 * 6  # every robot commanded every tick, warm-up included
    assert a["ticks"] == 4 and a["cpu_tick_p50_ms"] > 0 and a["step_ms"] > 0
    assert a["gather_scatter_ms"] >= 0 and sum(v for k, v in a.items() if k.startswith("stage_")) > 0
    c = run_tick(12, 1, periods=4, peers=6, warmup=2, seed=2)  # other poses: other commands
    assert c["digest"] != a["digest"]
    sub = run_tick(12, 2, periods=4, peers=0, warmup=2)
    assert sub["ticks"] == 8 and sub["cpu_period_ms"] > sub["cpu_tick_p50_ms"] * 0.5
    fits = fixed_and_per_robot([a, {**a, "robots": 24, "cpu_tick_p50_ms": a["cpu_tick_p50_ms"] + 1.2}])
    assert abs(fits[0]["cpu_tick_p50_per_robot_us"] - 100.0) < 1e-6


def test_the_cli_reports_json_and_refuses_bad_counts(capsys, tmp_path):
    out = tmp_path / "tick.json"
    assert main(["--tick", "--robots", "8,16", "--subticks", "1", "--periods", "2", "--digest-robots", "6",
                 "--json", str(out)]) == 0
    got = json.loads(out.read_text())
    assert [r["robots"] for r in got["rows"]] == [8, 16] and got["fits"][0]["subticks"] == 1
    assert len(got["step_digests"][0]["step_digest"]) == 64
    try:
        main(["--tick", "--subticks", "0"])
    except SystemExit as exc:
        assert exc.code == 2
    assert "--subticks in 1..8" in capsys.readouterr().err
