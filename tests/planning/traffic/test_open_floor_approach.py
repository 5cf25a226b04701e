"""A robot driving at a jammed one from afar is not sent to a pocket yet (issue 10, `planning.traffic.jams`,
``JamParams.approach_reach``).

Cut from the bundled warehouse's 30-minute lifelong run, 60 robots, seed 5, coordination on (main 171bf07:
80.7 tasks/min, the run's one 30 s window r018 32 s from 1122 s). r018 got a new goal at 1122 s, 3.4 m
away but 10.6 m by its route (west along the cross aisle y 15-15.5 m, round the rack end, back east), and
drove it at 0.47-0.5 m/s. At 1129 s r059, bound east for (29.85, 16.45), had been jammed 6 s at
(24.49, 14.89), and r018, 2.3 m east of it on the band of r059's path, was one of its blockers by
``approach`` (moving at it, not still): it was sent to a pocket, held there 6 s in vain (r059 had not
moved), and the 7 s it lost on its detour made its window. In the traced runs (seeds 2, 4, 5, 6) 22 of
the 31 pockets given to moving blockers 1.2 m or more from the jammed robot were held in vain, against 15
of 50 nearer: a robot driving at a jammed one pushes it back (PIBT's pushed agent, Okumura et al.,
"Priority inheritance with backtracking for iterative multi-agent path finding", Artificial Intelligence
310, 2022) only once it has reached it.
"""

from __future__ import annotations

import numpy as np

from bench.traffic import lifelong_map
from planning.traffic.coordinator import Coordinator
from planning.traffic.jams import JamParams, JamRule

R = 0.25
# the run's routes and positions [m] (seed 5, main 171bf07): r059 stood at P059 from 1123 s (its last
# progress); r018 drove west along its route, one position every 0.5 s from 1123 to 1129 s
P059, ROUTE059 = (24.49, 14.89), [[24.48, 14.21], [24.75, 14.95], [29.15, 16.45], [29.85, 16.45]]
ROUTE018 = [[29.38, 15.49], [24.85, 15.05], [24.65, 14.75], [24.65, 13.55], [26.95, 12.15], [28.75, 12.15]]
DRIVE018 = [(29.51, 15.82), (29.31, 15.86), (29.07, 15.87), (28.83, 15.82), (28.58, 15.78), (28.34, 15.73),
            (28.09, 15.68), (27.85, 15.63), (27.61, 15.60), (27.39, 15.60), (27.15, 15.59), (26.93, 15.56),
            (26.70, 15.51)]


def _drive(params: JamParams, on: int = 0) -> list[tuple[float, str, str, float]]:
    """r059 standing jammed, r018 driving the run's positions 1123 .. 1129 s and then ``on`` more steps of
    0.25 m (0.5 m/s) straight on at r059; updates every 0.5 s. Returns every pocket given (time, robot,
    for whom, the two robots' distance then [m])."""
    co = Coordinator(lifelong_map("warehouse")[0], R)
    co.jams = JamRule(co, params)
    co.set_goal("r059", ROUTE059, t=1123.0, max_speed=0.5)
    co.set_goal("r018", ROUTE018, t=1122.0, max_speed=0.5)
    last = np.array(DRIVE018[-1])
    way = (np.array(P059) - last) / np.hypot(*(np.array(P059) - last))
    track = [np.array(p) for p in DRIVE018] + [last + way * 0.25 * (j + 1) for j in range(on)]
    sent = []
    for k, q in enumerate(track):
        t = 1123.0 + 0.5 * k
        pos = {"r059": np.array(P059), "r018": q}
        for ch in co.update(t, pos):
            who = co.jams.aside(ch.robot)
            if who is not None:
                sent.append((t, ch.robot, who, float(np.hypot(*(q - np.array(P059))))))
    return sent


def test_a_robot_driving_at_a_jammed_one_from_afar_is_not_sent_aside():
    # main's rule: r018 is sent for r059 as soon as r059 is jammed, 2.2 m away (the run's pocket)
    old = _drive(JamParams(approach_reach=np.inf))
    assert [x[1:3] for x in old] == [("r018", "r059")], old
    assert old[0][0] == 1129.0 and old[0][3] > 2.0, old
    # with the reach nobody is sent while it drives up
    assert _drive(JamParams()) == []


def test_a_robot_driving_at_a_jammed_one_is_sent_aside_once_it_is_near():
    """The pusher whwin's stalls were made of (a robot driving head-on at a jammed one pushes it back)
    still gets its pocket, once it is within ``approach_reach``."""
    jp = JamParams()
    sent = _drive(jp, on=8)
    assert [x[1:3] for x in sent] == [("r018", "r059")], sent
    assert sent[0][3] < jp.approach_reach, sent
