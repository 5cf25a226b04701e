"""The jam rule on open floor must not cost more than it saves (issue 10, `planning.traffic.jams`).

Bundled warehouse, 60 robots, 600 simulated s: the rule sent robots that were merely still (not parked)
to pockets 90 times, 12 of them within 40 s of the same robot's previous pocket (robots sent 4-7 times):
a release restarts the robot's progress clock, so it had the lowest priority again and was the first
asked to step aside for the next jammed robot. A robot back from a pocket now rests (``rest``) before
it is sent to another one, unless it is parked at its goal.
"""

from __future__ import annotations

import numpy as np

from planning.scenario import grid_from_rects
from planning.traffic.coordinator import Coordinator
from planning.traffic.jams import JamParams, JamRule

R = 0.25


def _open_floor(w: float = 12.0, h: float = 8.0):
    t = 0.2
    return grid_from_rects(w, h, 0.05, rects=[[0, 0, w, t], [0, h - t, w, h], [0, 0, t, h], [w - t, 0, w, h]])


def _pockets_for_c(params: JamParams, b_goal: tuple[float, float] = (1.0, 4.0),
                   ) -> tuple[float, list[tuple[float, str, str]]]:
    """a (east) and b (west, bound for ``b_goal``) nose to nose, c waiting north of them for b's spot: b
    steps aside for a, a goes by, b comes back to its spot and stands there. Returns when b was released and
    every pocket given after that (time, robot, for whom)."""
    co = Coordinator(_open_floor(), R)
    co.jams = JamRule(co, params)
    co.set_goal("a", [[2.45, 4.0], [10.0, 4.0]], t=0.0, max_speed=0.5)
    co.set_goal("b", [[3.0, 4.0], list(b_goal)], t=1.0, max_speed=0.5)
    co.set_goal("c", [[3.0, 5.0], [3.0, 1.0]], t=1.0, max_speed=0.5)      # b is in c's way south
    pos = {"a": np.array([2.45, 4.0]), "b": np.array([3.0, 4.0]), "c": np.array([3.0, 5.0])}
    t_back, after = None, []
    t = 0.0
    while t <= 60.0:
        now = pos if t >= 1.0 else {"a": pos["a"]}
        for ch in co.update(t, now):
            who = co.jams.aside(ch.robot)
            if who is not None:
                if t_back is not None:
                    after.append((t, ch.robot, who))
                pos[ch.robot] = np.asarray(ch.path[-1])          # it drives to its pocket
            elif ch.robot == "b" and t_back is None:
                t_back = t
                pos["b"] = np.array([3.0, 4.0])                  # back in c's way, and stands there
        if co.jams.aside("b") == "a" and pos["a"][0] < 9.0:
            pos["a"] = np.array([9.0, 4.0])                      # a drives by while b is aside
        t += 0.5
    assert t_back is not None, "b was never sent aside for a and released"
    return t_back, after


def test_a_robot_back_from_a_pocket_rests_before_it_is_sent_to_another():
    jp = JamParams()
    t_back, after = _pockets_for_c(jp)
    b_again = [x for x in after if x[1] == "b"]
    assert all(t >= t_back + jp.rest for t, _r, _f in b_again), (t_back, after)
    assert b_again and b_again[0][2] == "c", (t_back, after)   # after its rest it makes room for c
    # the same jam without a rest: b is sent to a pocket for c as soon as it stands still again
    t0, after0 = _pockets_for_c(JamParams(rest=0.0))
    b0 = [x for x in after0 if x[1] == "b"]
    assert b0 and b0[0][0] < t0 + jp.jam_time and b0[0][2] == "c", (t0, after0)


def _parked_in_the_way() -> tuple[Coordinator, dict[str, np.ndarray]]:
    """Robot a on its way east along y = 4 m; robot p parked at its goal 0.55 m ahead, in a's way."""
    co = Coordinator(_open_floor(), R)
    co.set_goal("a", [[2.0, 4.0], [10.0, 4.0]], t=0.0, max_speed=0.5)
    co.set_goal("p", [[3.0, 4.0], [3.0, 4.0]], t=0.0, max_speed=0.5)
    return co, {"a": np.array([2.45, 4.0]), "p": np.array([3.0, 4.0])}


def _pocket_for_a(co, pos: dict, a_speed: float) -> tuple[float, float]:
    """Update ``co`` every 0.5 s for up to 30 s: "p" drives at once to the pocket it is sent to for "a",
    and "a" drives east at ``a_speed`` [m/s] once "p" is sent. Returns when "p" was sent and when it was
    given its route back [s]."""
    t, t_sent, t_back = 0.0, None, None
    while t <= 30.0 and t_back is None:
        for ch in co.update(t, pos):
            if ch.robot == "p" and co.jams.aside("p") == "a":
                t_sent = t
                pos["p"] = np.asarray(ch.path[-1])
            elif ch.robot == "p" and t_sent is not None:
                t_back = t
        if t_sent is not None:
            pos["a"] = pos["a"] + np.array([a_speed * 0.5, 0.0])
        t += 0.5
    assert t_sent is not None and t_back is not None
    return t_sent, t_back


def test_a_robot_in_a_pocket_in_vain_is_back_on_its_route_after_hold_time():
    """A pocket held in vain costs the robot in it ``hold_time`` (6 s, 12 s before) plus the drive."""
    co, pos = _parked_in_the_way()
    jp = co.jams.params
    t_sent, t_back = _pocket_for_a(co, pos, a_speed=0.0)                # a never gets by (it stays jammed)
    assert t_back - t_sent <= jp.hold_time + jp.period + 1e-9 and jp.hold_time <= 6.0
    assert co.jams.in_vain == 1 and co.jams.released == 0


def test_the_simulators_summary_counts_pockets_released_and_in_vain():
    """`SimTraffic.summary` (what `lodestar bench traffic`'s lifelong table shows) reports the jam rule's
    ``released`` and ``in_vain`` beside ``asides``: one pocket held in vain, then one the jammed robot
    got by."""
    from planning.control import ControllerParams
    from planning.traffic.sim import SimTraffic

    st = SimTraffic(_open_floor(), R, ControllerParams())
    co = st.co
    co.set_goal("a", [[2.0, 4.0], [10.0, 4.0]], t=0.0, max_speed=0.5)
    co.set_goal("p", [[3.0, 4.0], [3.0, 4.0]], t=0.0, max_speed=0.5)     # parked at its goal, in a's way
    pos = {"a": np.array([2.45, 4.0]), "p": np.array([3.0, 4.0])}
    t, sent = 0.0, 0
    while t <= 120.0 and co.jams.released == 0:
        for ch in co.update(t, pos):
            if co.jams.aside(ch.robot) == "a":
                sent += 1
                pos["p"] = np.asarray(ch.path[-1])
                if sent == 2:
                    pos["a"] = np.array([6.0, 4.0])                 # the second time, a gets by
            elif ch.robot == "p":
                pos["p"] = np.array([3.0, 4.0])                     # back to its goal, in a's way again
        t += 0.5
    s = st.summary()
    assert (s["asides"], s["in_vain"], s["released"]) == (2, 1, 1), (s["asides"], s["in_vain"], s["released"])


def _arriving_b_pockets(params: JamParams, off: float) -> tuple[float, list[tuple[float, str, str]]]:
    """`_pockets_for_c`'s jam with b ``off`` metres short of its goal (within ``parked_distance``): b
    stands in a's way and in c's; b steps aside for a, a goes by, b comes back to where it stood."""
    return _pockets_for_c(params, b_goal=(3.0 - off, 4.0))


def test_a_robot_arriving_at_its_goal_rests_like_any_and_one_at_it_does_not():
    """Only a robot at its goal (``at_goal``) is sent to another pocket before its rest. One within
    ``parked_distance`` but not there yet is still arriving: on open floor in a lifelong run every robot
    that arrives gets its next task at once, so the robots "parked" there are all arriving ones (measured:
    bundled warehouse, 60 robots, 30 min, seed 2, r009 0.3-0.5 m short of its goal at a crossing, sent to
    pockets for r010, r020 and r030 at 893.5, 903.5 and 914.5 s: 49 s without a task)."""
    jp = JamParams()
    t_back, after = _arriving_b_pockets(jp, 0.3)
    b_again = [x for x in after if x[1] == "b"]
    assert b_again and all(t >= t_back + jp.rest for t, _r, _f in b_again), (t_back, after)
    t0, after0 = _arriving_b_pockets(jp, 0.05)          # at its goal: it may be moved again at once
    b0 = [x for x in after0 if x[1] == "b"]
    assert b0 and b0[0][0] < t0 + jp.jam_time and b0[0][2] == "c", (t0, after0)


def test_a_robot_in_a_pocket_is_released_once_the_jammed_robot_is_past_where_it_stood():
    """The jammed robot has gone by once it is past the spot its blocker stood on (along its way), not
    only once it is ``pass_distance`` farther from the pocket than it was: a pocket beside its way is
    nearest when it drives by, so that test ended the hold at ``hold_time`` and counted it in vain
    (measured: bundled warehouse, 60 robots, 30 min, seed 2: 198 of 295 pockets "in vain", and in 184 of
    them the jammed robot had made progress during the hold, 2.0 m driven at the median)."""
    co, pos = _parked_in_the_way()
    jp = co.jams.params
    t_sent, t_back = _pocket_for_a(co, pos, a_speed=0.5)                # a drives east at 0.5 m/s
    x_back = 2.45 + 0.25 * (t_back - t_sent) / 0.5
    assert t_back - t_sent < jp.hold_time - 1.0, (t_sent, t_back, x_back)   # not held to the end
    assert x_back >= 3.0 + 2 * R, (t_sent, t_back, x_back)                 # a was past p's spot
    assert co.jams.released == 1 and co.jams.in_vain == 0
