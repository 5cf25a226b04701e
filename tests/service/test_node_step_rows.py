"""The tick packs its robots' poses once (`service.node_tick._Packed`) and hands the controller's step the
packed rows, its own robots' and the obstacles' (`MapControl.peer_poses`) together: exactly
``rows_array(poses.values(), 5)``, so the commands are the same bytes as when the step packs them itself
(docs/sharding.md, scale4)."""

from __future__ import annotations

import pytest

import planning.control.controller as cc
from bench.tick_cost import run_tick
from planning.control.batch import rows_array


@pytest.mark.parametrize("kw", [dict(n=60, subticks=1, workers=2), dict(n=40, subticks=4, peers=40)])
def test_the_step_gets_the_dicts_rows_packed_and_the_commands_do_not_change(monkeypatch, kw):
    real = cc.Controller.step
    seen: list[tuple[bool, bool]] = []  # (rows given, equal to the dict's values packed)
    drop = [False]

    def spy(self, t, poses, tracks, dt, pose_age=None, rows=None):
        want = rows_array(poses.values(), 5)
        seen.append((rows is not None, rows is not None and rows.dtype == want.dtype
                     and rows.shape == want.shape and rows.tobytes() == want.tobytes()))
        return real(self, t, poses, tracks, dt, pose_age, rows=None if drop[0] else rows)

    monkeypatch.setattr(cc.Controller, "step", spy)
    n, k = kw.pop("n"), kw.pop("subticks")
    a = run_tick(n, k, periods=4, warmup=2, stages=False, **kw)
    assert len(seen) >= 6 and all(g and same for g, same in seen)
    drop[0] = True  # the step packs the dict itself: the same commands
    b = run_tick(n, k, periods=4, warmup=2, stages=False, **kw)
    assert a["digest"] == b["digest"] and a["commands"] == b["commands"] > 0
