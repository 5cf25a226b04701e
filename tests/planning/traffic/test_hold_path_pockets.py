"""A robot on its way to a wait point may step aside for a jammed robot (issue 10, `JamRule._movable`).

A 30 s window of the 30-minute, 60-robot narrow-map run (`bench.traffic.lifelong_run(lifelong_map(
"narrow 0.9 m aisles")[0], 60, 1800, True, 3)`, main 61568ec; docs/traffic-rounds.md, "A robot pushed into a
passage behind one backing out of it"), cut from a trace of the run: on open floor north of the racks'
east end r009, on its way to a wait point of aisle 36's east mouth (a hold path, not asking yet: more than
``grant_distance`` from the mouth along its route), and r043, driving east to a goal with no passage ahead,
stood nose to nose 0.55 m apart from 904 to 940 s with nobody else within 2 m (r009 40 s and r043 43 s
without progress). The jam rule jammed r043 but never sent r009 aside: a robot with a hold path was not
movable, and with a blocker in its band r043 was not re-planned either.
"""

from __future__ import annotations

import numpy as np

from bench.traffic import lifelong_world
from planning.guidance import plan_waypoints
from planning.traffic import Coordinator

R = 0.25
WORLD = lifelong_world("narrow")
A_043 = np.array([24.47, 22.27])      # r043 at 910 s, its goal (36.75, 20.75)
A_009 = np.array([24.89, 21.91])      # r009, 0.55 m south-east of it, its goal (9.25, 18.85) by aisle 36


def _scene() -> Coordinator:
    co = Coordinator(WORLD, R)

    def route(a, g):
        wp = plan_waypoints(co.grid, a, np.asarray(g, float), robot_radius=R)
        assert wp.ok
        return np.asarray(wp.waypoints, float)

    co.set_goal("r043", route(A_043, [36.75, 20.75]), t=0.0, max_speed=0.5)
    t = 0.0
    while t < 1.0:       # r043 alone for 1 s: its clock runs longer, its priority higher (the run's)
        t = round(t + 0.05, 2)
        co.update(t, {"r043": A_043})
    co.set_goal("r009", route(A_009, [9.25, 18.85]), t=t, max_speed=0.5)
    return co


def test_a_robot_on_its_way_to_a_wait_point_steps_aside_for_a_jammed_robot_nose_to_nose_with_it():
    co = _scene()
    assert co.crossings("r043") == []
    r9 = co._robots["r009"]
    assert r9.hold and r9.t_req is None and not r9.granted and co.crossings("r009")[0].passage == 36
    pos = {"r043": A_043, "r009": A_009}
    t = 1.0
    while co.jams.aside("r009") is None and t < 20.0:      # both stand still
        t = round(t + 0.05, 2)
        co.update(t, pos)
    assert co.jams.aside("r009") == "r043", t
    assert t <= 1.0 + co.jams.params.jam_time + 0.5, t   # as soon as r043 is jammed
    q = co._robots["r009"].path[-1]
    assert np.hypot(*(q - A_043)) > np.hypot(*(A_009 - A_043))   # not nearer the jammed robot


def test_a_robot_held_beside_a_goal_another_robot_has_is_still_not_moved():
    """Goal reservation's wait spot (`GoalRule`) stays the goal rule's: a robot held there is not sent to
    a pocket (only one on its way to a wait point it has not asked for is now movable)."""
    co = _scene()
    orig = co.goals.waiting_for           # as if held for another robot at that goal (`GoalRule._hold`)
    co.goals.waiting_for = lambda rid: "other" if rid == "r009" else orig(rid)
    pos = {"r043": A_043, "r009": A_009}
    t = 1.0
    while t < 12.0:
        t = round(t + 0.05, 2)
        co.update(t, pos)
        assert co.jams.aside("r009") is None, t
