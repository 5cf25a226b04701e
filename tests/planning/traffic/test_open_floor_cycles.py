"""Two jammed robots in each other's way, both back from a pocket: the lower-priority one steps aside
(issue 10, `planning.traffic.jams`, ``JamParams.cycle_rest``).

Cut from the bundled warehouse's 30-minute lifelong run, 60 robots, seed 4, coordination on (main
68c1d12: 77.7 tasks/min, the run's two 30 s windows r001 33 s from 296 s and r031 38 s from 285 s).
At 312 s r001 (bound south, for (19.95, 5.85)) and r031 (bound north-west, for (6.15, 11.95)) stood nose
to nose 0.56 m apart at (23.1, 8.2), each among the other's blockers. Both had come back from a pocket
(r031 at 301 s, r001 at 306 s, both held in vain), so ``rest`` (30 s) exempted each from another: r001,
jammed longer, could not send r031 (resting), and r031 could not send r001 (higher priority). The rule
did nothing for either for 10 s, until the local controllers had turned them past each other (322 s).
``rest`` is there so that a robot making progress is not sent aside again and again; a robot standing
still in a cycle of two with a jammed robot of higher priority loses nothing to a pocket, and PIBT's rule
(Okumura et al., "Priority inheritance with backtracking for iterative multi-agent path finding",
Artificial Intelligence 310, 2022) has the lower-priority agent of a conflict move, whatever else.
"""

from __future__ import annotations

import numpy as np

from bench.traffic import lifelong_map
from planning.traffic.coordinator import Coordinator
from planning.traffic.jams import JamParams, JamRule

R = 0.25
# the run's positions [m] at 312 s and the routes the two had then (seed 4, main 68c1d12)
P001, ROUTE001 = (23.06, 8.47), [[22.97, 8.12], [22.85, 6.55], [21.75, 5.85], [19.95, 5.85]]
P031, ROUTE031 = (23.12, 7.91), [[24.42, 6.82], [24.45, 6.85], [19.65, 9.85], [14.35, 9.85],
                                 [11.55, 11.95], [6.15, 11.95]]
WAY031 = np.array([-4.8, 3.0]) / np.hypot(4.8, 3.0)       # the direction of r031's route there


def _nose_to_nose(params: JamParams, vain: dict[str, str] | None = None) -> list[tuple[float, str, str]]:
    """The two robots standing where they stood from 303 s (r001's progress clock: 3 s older, as in the
    run), r031 back from a pocket at 301 s and r001 at 306 s (held in vain for ``vain``'s robots, robot ->
    for whom; in the run for others: r031's for r022, r001's for r047); updates every 0.5 s from 306 s to
    330 s. Returns every pocket given (time, robot, for whom)."""
    co = Coordinator(lifelong_map("warehouse")[0], R)
    co.jams = JamRule(co, params)
    co.set_goal("r001", ROUTE001, t=303.0, max_speed=0.5)
    co.set_goal("r031", ROUTE031, t=306.0, max_speed=0.5)
    co.jams._back.update({"r031": 301.0, "r001": 306.0})   # both back from a pocket held in vain
    if vain:
        co.jams._vain.update(vain)
    pos = {"r001": np.array(P001), "r031": np.array(P031)}
    sent = []
    for k in range(int((330.0 - 303.0) / 0.5) + 1):
        t = 303.0 + 0.5 * k
        for ch in co.update(t, pos if t >= 306.0 else {"r001": pos["r001"]}):
            who = co.jams.aside(ch.robot)
            if who is not None:
                sent.append((t, ch.robot, who))
    return sent


def test_the_lower_priority_robot_of_a_jammed_pair_steps_aside_while_resting():
    jp = JamParams()
    sent = _nose_to_nose(jp)
    assert sent, "nobody stepped aside"
    t, robot, for_robot = sent[0]
    assert (robot, for_robot) == ("r031", "r001"), sent      # the one jammed for less time moves
    assert t <= 303.0 + jp.jam_time + jp.period, sent        # as soon as r001 is jammed
    # main's rule: both rest, nobody is sent anywhere until r031's rest is over (331 s)
    assert _nose_to_nose(JamParams(cycle_rest=False)) == []


def test_no_exception_for_the_robot_the_last_pocket_was_held_in_vain_for():
    """No pocket twice in vain (`test_jam_stalls.py`'s narrow one-shot scene): had r031's pocket at 301 s
    been held in vain for r001 itself, stepping aside for r001 did not help, and the exception does not
    send r031 aside for it again during its rest, whatever r001's progress since (r001's own pocket drive
    counts as progress and clears the rule's 60 s memory of the jam). Nobody is sent, as without the
    exception."""
    assert _nose_to_nose(JamParams(), vain={"r031": "r001"}) == []
    # ... while a pocket held in vain for another robot does not stop it
    assert [x[1:] for x in _nose_to_nose(JamParams(), vain={"r031": "r022"})][:1] == [("r031", "r001")]


def _driving_at(params: JamParams) -> list[tuple[float, str, str]]:
    """r031 driving along its route (north-west) at 0.3 m/s up to where it stood at 312 s, past r001
    (standing, jammed from 309 s), 303 .. 312 s, both resting as above: every pocket given (time, robot,
    for whom)."""
    co = Coordinator(lifelong_map("warehouse")[0], R)
    co.jams = JamRule(co, params)
    co.set_goal("r001", ROUTE001, t=303.0, max_speed=0.5)
    co.set_goal("r031", ROUTE031, t=306.0, max_speed=0.5)
    co.jams._back.update({"r031": 301.0, "r001": 306.0})
    sent = []
    for k in range(19):
        t = 303.0 + 0.5 * k
        pos = {"r001": np.array(P001), "r031": np.array(P031) - WAY031 * 0.15 * (18 - k)}
        for ch in co.update(t, pos):
            who = co.jams.aside(ch.robot)
            if who is not None:
                sent.append((t, ch.robot, who))
    return sent


def test_a_resting_robot_driving_at_a_jammed_one_is_left_alone():
    """``rest`` still protects a robot making progress: r031 driving at r001 (a blocker of it by
    ``approach``, not still) is not sent to a pocket during its rest, and is without one."""
    assert _driving_at(JamParams()) == []
    assert [x[1:] for x in _driving_at(JamParams(rest=0.0))][:1] == [("r031", "r001")]
