"""Goal reservation: one robot per goal, the others wait beside it (issue 10, `planning.traffic.goals`).

The rule on its own (the coordinator fed positions by hand, open floor 16 x 10 m), then two robots sent
to one goal on the narrow-aisle warehouse of the lifelong bench, simulated: on main the second drove
onto the first and was held off by the safety layer at the goal's edge.
"""

from __future__ import annotations

import numpy as np

from bench.traffic import RADIUS, SPEED, lifelong_world
from planning.scenario import RobotSpec, Scenario, grid_from_rects
from planning.simulate import SIM_STATES, run_scenarios
from planning.traffic.coordinator import Coordinator
from planning.vocabulary import RobotState

R = 0.25
G = np.array([8.0, 5.0])


def _open() -> Coordinator:
    return Coordinator(grid_from_rects(16, 10, 0.1, rects=[]), R)


def _drive(co: Coordinator, pos: dict, t: float) -> list:
    return co.update(t, {k: np.asarray(v, float) for k, v in pos.items()})


def test_two_robots_one_goal_the_first_arrives_the_second_waits_beside_then_arrives_after_it_leaves():
    co = _open()
    a = co.set_goal("a", [[5.0, 5.0], G], t=0.0, max_speed=0.5)       # 3 m away: at the goal's approach
    b = co.set_goal("b", [[14.0, 5.0], G], t=0.0, max_speed=0.5)      # 6 m away: drives on for now
    assert not a.hold and not b.hold and co.goals.key("a") is not None and co.goals.key("b") is None
    assert _drive(co, {"a": (6.0, 5.0), "b": (12.0, 5.0)}, 2.0) == []
    ch = _drive(co, {"a": (7.0, 5.0), "b": (11.2, 5.0)}, 4.0)         # b comes within 3.5 m: it queues
    assert [c.robot for c in ch] == ["b"] and ch[0].hold
    assert co.waiting("b") and co.waiting_for("b") == "a" and not co.waiting("a")
    spot = ch[0].path[-1]
    assert float(np.hypot(*(spot - G))) >= 2 * R + co.goals.params.margin   # beside the goal, off its disc
    assert spot[0] > G[0]                                      # on b's side: no crossing of a's way in
    # a drives in and stands at its goal; b stands at its spot and keeps waiting
    for k, x in enumerate(np.linspace(7.0, 8.0, 5)):
        assert _drive(co, {"a": (x, 5.0), "b": spot}, 4.5 + k) == []
        assert co.waiting_for("b") == "a"
    # a's next task: b is released to its goal straight from the spot
    co.set_goal("a", [G, [2.0, 2.0]], t=10.0, max_speed=0.5)
    ch = _drive(co, {"a": G, "b": spot}, 10.1)
    assert [c.robot for c in ch] == ["b"] and not ch[0].hold
    np.testing.assert_allclose(ch[0].path[-1], G)
    assert not co.waiting("b") and co.waiting_for("b") is None
    assert co.goals.summary()["goal_holds"] == 1
    np.testing.assert_allclose(co.goals.waited, [10.1 - 4.0])


def test_a_robot_standing_at_its_goal_keeps_it_and_a_far_one_holds_nobody_up():
    co = _open()
    co.set_goal("a", [[2.0, 5.0], G], t=0.0, max_speed=0.5)
    _drive(co, {"a": G}, 20.0)                                # a stands at its goal
    b = co.set_goal("b", [[9.0, 5.0], G], t=20.0, max_speed=0.5)     # 1 m away: queued behind a
    assert b.hold and co.waiting_for("b") == "a"
    assert co.goals.key("a") < co.goals.key("b")
    # a far robot with a goal near c's: c, near, goes first and is not held for it
    c = co.set_goal("c", [[15.0, 9.0], [3.0, 2.0]], t=20.0, max_speed=0.5)
    d = co.set_goal("d", [[4.0, 2.0], [3.0, 2.2]], t=20.0, max_speed=0.5)
    assert not c.hold and not d.hold and co.goals.key("c") is None and co.goals.key("d") is not None


def test_three_robots_one_goal_queue_in_order_and_never_wait_in_a_cycle():
    co = _open()
    starts = {"a": [5.5, 5.0], "b": [11.0, 5.0], "c": [8.0, 8.2]}   # 2.5, 3 and 3.2 m away
    paths = {r: co.set_goal(r, [s, G], t=0.0, max_speed=0.5) for r, s in starts.items()}
    assert not paths["a"].hold and paths["b"].hold and paths["c"].hold
    pos = {r: (p.path[-1] if p.hold else np.asarray(starts[r])) for r, p in paths.items()}
    _drive(co, pos, 0.5)
    assert co.waiting_for("b") == "a" and co.waiting_for("c") == "a"
    spots = [co._robots[r].path[-1] for r in ("b", "c")]
    assert np.hypot(*(spots[0] - spots[1])) >= 2 * R + co.goals.params.gap   # two spots, not one
    # the waits-for relation is the keys' order: acyclic
    keys = {r: co.goals.key(r) for r in starts}
    for r in starts:
        w = co.waiting_for(r)
        assert w is None or keys[w] < keys[r]
    # a leaves: b (the earlier of the two) goes, c now waits for b
    co.set_goal("a", [G, [1.0, 1.0]], t=8.0, max_speed=0.5)
    pos["a"] = G
    ch = _drive(co, pos, 8.1)
    assert [c.robot for c in ch] == ["b"]
    assert co.waiting_for("c") == "b"
    co.set_goal("b", [G, [15.0, 1.0]], t=12.0, max_speed=0.5)
    ch = _drive(co, pos, 12.1)
    assert [c.robot for c in ch] == ["c"] and co.waiting_for("c") is None


def test_a_goal_freed_by_a_new_goal_releases_the_waiting_robot_before_the_holder_arrives():
    co = _open()
    co.set_goal("a", [[5.0, 5.0], G], t=0.0, max_speed=0.5)
    b = co.set_goal("b", [[11.0, 5.0], G], t=0.0, max_speed=0.5)
    assert b.hold
    _drive(co, {"a": (5.5, 5.0), "b": b.path[-1]}, 1.0)
    co.set_goal("a", [[5.5, 5.0], [5.0, 1.0]], t=2.0, max_speed=0.5)   # a gives its goal up
    ch = _drive(co, {"a": (5.5, 5.0), "b": b.path[-1]}, 2.1)
    assert [c.robot for c in ch] == ["b"] and not ch[0].hold
    assert co.goals.conflicts("b") == set() and co.goals.key("b") is None   # no conflict left: no key


def test_distinct_goals_far_enough_apart_take_no_part():
    co = _open()
    co.set_goal("a", [[4.0, 5.0], G], t=0.0, max_speed=0.5)
    b = co.set_goal("b", [[14.0, 5.0], G + [2 * R + 0.11, 0.0]], t=0.0, max_speed=0.5)
    assert not b.hold and co.goals.conflicts("a") == set() and co.goals.summary()["goal_shared"] == 0
    assert _drive(co, {"a": (4.0, 5.0), "b": (14.0, 5.0)}, 0.5) == []


def test_the_wait_spot_keeps_off_walls_passages_and_other_goals():
    # a 0.9 m corridor (a passage) runs east of the goal; a third robot's goal lies on b's side
    g = grid_from_rects(16, 10, 0.1, rects=[[9.5, 0, 16, 4.55], [9.5, 5.45, 16, 10]])
    co = Coordinator(g, R)
    co.set_goal("a", [[5.0, 5.0], G], t=0.0, max_speed=0.5)
    co.set_goal("c", [[2.0, 8.0], G + [0.0, 1.0]], t=0.0, max_speed=0.5)
    b = co.set_goal("b", [[8.0, 8.0], G], t=0.0, max_speed=0.5)
    assert b.hold
    spot = b.path[-1]
    assert co.goals._passage_distance()[tuple(g.world_to_cells(spot[None])[0][::-1])] >= 0.6
    assert float(np.hypot(*(spot - (G + [0.0, 1.0])))) >= 2 * R + 0.15
    assert g.distance_field()[tuple(g.world_to_cells(spot[None])[0][::-1])] >= R + 0.15


def test_two_robots_sent_to_one_goal_in_the_narrow_warehouse_take_it_in_turn():
    # the walkers' window on main: "r042 93 s at (23.25, 17.55), the goal r009 and r036 shared", in the
    # cross aisle between two rack ends; two robots 3 m north and south of it, each given a task back
    # where it came from on arrival (the lifelong bench's rule). On main neither arrived in 60 s: they
    # met at the goal, the safety layer held them 0.51 m apart, a 0.12 m and b 0.28 m from it.
    grid = lifelong_world("narrow")
    goal, sa, sb = (23.25, 17.55), (23.5, 20.5), (23.0, 14.55)
    robots = (RobotSpec("a", sa, goal, SPEED, RADIUS), RobotSpec("b", sb, goal, SPEED, RADIUS))
    sc = Scenario("one goal", grid, 0.05, 25.0, "predictive", 20.0, {}, robots, ())
    arrived: dict[str, float] = {}

    def retask(_q, rid, t, pos):
        if rid in arrived or np.hypot(*(np.asarray(pos) - goal)) > 0.3:
            return None
        arrived[rid] = t
        return sa if rid == "a" else sb

    res = run_scenarios([sc], coordination=True, retask=retask)[0]
    assert set(arrived) == {"a", "b"}, f"arrived: {arrived}"
    first, second = sorted(arrived, key=arrived.get)
    q = res.log.robot_ids.index(second)
    waiting = res.log.state[:, q] == SIM_STATES.index(RobotState.WAITING)
    assert waiting.any()                                     # it said so: state "waiting"
    t_wait = res.log.t[waiting]
    assert t_wait.max() <= arrived[first] + 0.5              # released as the first left (its next task)
    d = np.hypot(*(res.log.pos[:, q] - goal).T)
    before = res.log.t < arrived[first]
    assert d[before & (res.log.t > 2.0)].min() >= 2 * RADIUS + 0.1 - 0.05    # beside, not on the first
    gap = np.hypot(*(res.log.pos[:, 0] - res.log.pos[:, 1]).T)
    assert gap.min() > 2 * RADIUS + 0.3
    assert sum(m.robot_collisions + m.wall_collisions for m in res.robots) == 0


def test_a_robot_waiting_beside_a_goal_is_never_jammed_or_replanned():
    # the jam rule re-plans a robot without progress for ``jam_time`` (6 s) that nobody blocks: a robot
    # waiting at its spot has none by design and must keep its wait (`JamRule._may_jam`)
    co = _open()
    co.set_goal("a", [[5.0, 5.0], G], t=0.0, max_speed=0.5)
    b = co.set_goal("b", [[11.0, 5.0], G], t=0.0, max_speed=0.5)
    spot = b.path[-1]
    for k in range(60):                                        # 30 s, a short of its goal the whole time
        ch = _drive(co, {"a": (6.0, 5.0), "b": spot}, 0.5 * (k + 1))
        assert "b" not in [c.robot for c in ch]
    assert co.waiting_for("b") == "a"
    np.testing.assert_allclose(co._robots["b"].path[-1], spot)
