"""Smoke run of `lodestar bench wire` at a tiny size through the CLI: the report's shape, no timing."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bench import wire as bench_wire

LODESTAR = str(Path(sys.executable).with_name("lodestar"))


@pytest.mark.timeout(120)
def test_bench_wire_tiny(tmp_path):
    out = tmp_path / "wire.json"
    r = subprocess.run([LODESTAR, "bench", "wire", "--rounds", "1", "--round-ms", "0.2", "--json", str(out)],
                       capture_output=True, text=True, timeout=100)
    assert r.returncode == 0, r.stdout + r.stderr
    doc = json.loads(out.read_text())
    assert doc["benchmark"] == "wire" and doc["goal_ratio"] == 1.5
    cases = {row["case"]: row for row in doc["rows"]}
    assert {"pose decode", "500 tracks decode", "1000 batched poses decode", "encode_command"} <= cases.keys()
    for row in doc["rows"]:
        for k in ("ours_us", "peer_us", "raw_us", "ratio"):
            assert math.isfinite(row[k]) and row[k] > 0, (k, row)
    assert cases["pose decode"]["old_us"] > 0 and isinstance(cases["pose decode"]["met"], bool)


def test_bad_arguments_are_refused(capsys):
    with pytest.raises(SystemExit) as e:
        bench_wire.main(["--rounds", "0"])
    assert e.value.code == 2 and "--rounds" in capsys.readouterr().err


def test_the_three_decoders_read_the_same_values():
    bench_wire.check_same_values(bench_wire.payloads(np.random.default_rng(3)))
