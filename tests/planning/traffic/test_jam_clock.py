"""The jam clock counts only the time a robot was free to move (issue 10, `planning.traffic.jams`).

Narrow map, 60 robots, 30 min (docs/traffic.md "The last windows of the narrow map", "Not met"): robots were
re-planned by the jam rule 0.05-0.45 s after a wait the coordinator imposed ended (a grant after a queue, the
release of a back-out hold). The rule's clock had kept running through the wait, so the robot counted as
jammed the moment it was released, and the re-plan dropped or re-routed the turn it had just been given.
Re-enacted on a small map by driving the `Coordinator` with positions only, as the other traffic unit tests
do; the test fails on the code before the fix (a re-plan in the very update that gave the grant).
"""

from __future__ import annotations

import numpy as np

from planning.scenario import grid_from_rects
from planning.traffic import Coordinator
from planning.traffic.jams import JamParams

# a 10 m room (x < 10) and a 4 m one (x > 16) joined by two corridors 0.9 m wide
RECTS = [[10, 0, 16, 1.55], [10, 2.45, 16, 4.55], [10, 5.45, 16, 7]]
SOUTH = 2.0
R = 0.25


def test_a_robot_granted_after_a_long_queue_is_not_jammed_at_once():
    """``a`` queues at the south corridor's west wait point for 20 s while ``h`` comes through it the other
    way (slowly), then is granted. Standing still for a moment after the grant (a robot starts moving a tick
    or two later) must not make it jammed: its clock starts at the grant, so the jam rule leaves its path
    (the grant) alone for ``jam_time``."""
    co = Coordinator(grid_from_rects(20, 7, 0.05, rects=RECTS), R)
    co.router = None            # no way round: the scene is the one corridor
    co.set_goal("h", [[15.5, SOUTH], [2.0, SOUTH]], t=0.0, max_speed=0.5)   # west through it
    co.set_goal("a", [[9.0, SOUTH], [18.0, SOUTH]], t=0.0, max_speed=0.5)         # a: east through it
    jp = JamParams()
    pa = np.array([9.0, SOUTH])
    t, t_grant, changes = 0.0, None, []
    while t <= 40.0:
        xh = 15.5 - 0.3 * t                                  # h leaves the corridor to the north-west
        ph = np.array([max(xh, 9.6), SOUTH + max(0.0, 9.6 - xh)])
        for c in co.update(t, {"h": ph, "a": pa}):
            if c.robot == "a":
                changes.append((t, c.hold))
        if t_grant is None and co._robots["a"].granted:
            t_grant = t
            assert co.jams.restarts == 0
        if t_grant is not None and t >= t_grant + jp.jam_time + 1.0:
            break
        t += 0.5
    assert t_grant is not None and t_grant >= 2 * jp.jam_time     # it queued long enough to be "jammed"
    after = [tc for tc, hold in changes if tc > t_grant]
    # nothing touches the grant before ``jam_time`` without progress from the wait's last step (the rule
    # runs every ``period``: the grant came in the coordinator's part of the update after it)
    assert all(tc >= t_grant + jp.jam_time - jp.period for tc in after), (t_grant, changes)
    # and the clock still runs after it: a robot that then does not move is re-planned as before
    assert co.jams.restarts >= 1 and after, (t_grant, changes)
