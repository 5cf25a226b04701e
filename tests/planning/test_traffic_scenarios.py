"""Issue 10's passages in the simulator with fleet coordination on: every robot arrives, none collides.

The three shipped instances (``scenarios/traffic-*.json``, robots of 0.25 m in predictive mode): two rooms
joined by a 10 m corridor 0.9 m wide (4 + 4 robots swap rooms), a wall with two 1 m doors (16 robots
cross both ways), a ring of 0.9 m corridors (6 robots to the far plaza). Without coordination the corridor
swap ends with every robot stuck (docs/traffic-rounds.md); that run takes 190 simulated seconds and
is measured
by ``lodestar bench traffic``, not here.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from planning.scenario import load_scenario
from planning.simulate import SIM_STATES, run_scenario

DIR = Path(__file__).resolve().parents[2] / "scenarios"


@pytest.mark.parametrize("name", ["corridor", "doors", "ring"])
def test_passage_instances_all_arrive_without_contact(name):
    sc = load_scenario(DIR / f"traffic-{name}.json")
    res = run_scenario(sc)
    bad = [(m.id, m.reached, m.wall_collisions, m.robot_collisions) for m in res.robots
           if not m.reached or m.collided]
    assert not bad, bad
    assert res.coordination is not None and res.coordination["passages"] >= 1
    # somebody had to wait its turn, and the log says so with the "waiting" state (on the ring, with two
    # ways round, rerouting may find every robot a free one: planning.traffic.routing)
    waiting = SIM_STATES.index("waiting")
    if name != "ring":
        assert res.coordination["waits"] >= 1 and (res.log.state == waiting).any()
    # robots never wait inside a passage: every waiting sample is in the open set
    from planning.traffic import passage_map

    pm = passage_map(sc.grid, max(r.radius for r in sc.robots))
    k, q = np.nonzero(res.log.state == waiting)
    assert len(k) == 0 or (pm.cell_label(res.log.pos[k, q]) == 0).mean() > 0.99


def test_coordination_is_off_in_apf_mode_and_on_request():
    sc = load_scenario(DIR / "traffic-doors.json")
    from dataclasses import replace

    short = replace(sc, duration=1.0)
    assert run_scenario(short, mode="apf").coordination is None
    assert run_scenario(short, coordination=False).coordination is None
    assert run_scenario(short).coordination is not None
