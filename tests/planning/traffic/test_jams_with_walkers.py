"""The jam rule with walkers about (issue 10, `planning.traffic.jams`, `planning.traffic.walkers`).

The coordinator now gets the moving-obstacle tracks the controllers get (`SimTraffic.after_step` passes
the world's tracks to `Coordinator.update`, as the node's worker does). Scene cut from a trace of the
bundled warehouse, 60 robots, 8 walkers (`bench.traffic.lifelong_run(lifelong_map("warehouse")[0], 60,
600, True, 1, lifelong_obstacles(lanes, 8))`, main 68c1d12): r009, southbound at (24.56, 8.23) in the cross
aisle x = 23.75 that walker o6 paces (o6 0.93 m from it, walking north at 0.5 m/s), 6 s without progress:
main re-planned its route at 15.0 s and sent r005 and r035, coming north up the same aisle, to pockets for
it at 15.5 s; the walker, not the robots, held it up (docs/obstacles.md, walkers3).
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from bench.traffic import lifelong_world
from planning.control.batch import Tracks
from planning.controller import ControllerParams
from planning.traffic.jams import JamParams, JamRule
from planning.traffic.sim import SimTraffic
from planning.traffic.walkers import WalkerParams

R = 0.25
WORLD = lifelong_world("warehouse")

#: robot -> (position at 15.0 s, the rest of its route to the goal) [m]
SCENE = {
    "r005": ([24.48, 6.40], [[24.65, 11.35], [26.25, 12.35], [27.55, 12.35]]),
    "r009": ([24.56, 8.23], [[24.65, 3.05], [25.55, 2.45], [28.75, 2.45]]),
    "r020": ([22.88, 11.13], [[27.05, 8.25], [35.55, 8.25]]),
    "r033": ([24.19, 5.10], [[23.55, 5.25]]),
    "r035": ([24.43, 5.83], [[24.65, 6.15], [24.65, 21.85], [27.55, 23.65], [30.75, 23.65]]),
    "r050": ([22.93, 6.53], [[22.85, 6.65], [22.85, 19.45]]),
}
#: the walkers at 15.0 s: o6 beside r009, the others at least 8 m off
WALKERS = Tracks(np.array([[13.25, 8.7], [23.75, 16.3], [1.8, 9.5], [34.6, 15.5], [13.25, 16.3], [23.75, 8.7],
                           [1.8, 15.5], [34.6, 9.5]]),
                 np.array([[0, 0.5], [0, -0.5], [0, 0.5], [0, -0.5], [0, -0.5], [0, 0.5], [0, -0.5],
                           [0, 0.5]]),
                 np.full(8, 0.3), [f"o{k}" for k in range(1, 9)])


class _Ctrl:
    """The controller's side `SimTraffic.after_step` talks to: paths set, per robot key."""

    def __init__(self) -> None:
        self.paths: dict[str, np.ndarray] = {}
        self.set: list[tuple[str, np.ndarray]] = []

    def path(self, key: str) -> np.ndarray:
        return self.paths[key]

    def set_path(self, key: str, path) -> None:
        self.paths[key] = np.asarray(path, float)
        self.set.append((key, self.paths[key]))


def _run(tracks: Tracks, scene: dict, first: str, until: float = 9.0,
         params: JamParams | None = None) -> tuple[SimTraffic, _Ctrl]:
    """The robots of ``scene`` standing still, ``first`` from t = 0 and the others from 2 s (their progress
    clocks start when the rule first sees them: ``first`` is jammed first, the others are still robots of
    lower priority, as in the cut), the rule stepped every 0.5 s with ``tracks`` (the same snapshot each
    step: the walkers stay where the cut found them)."""
    st = SimTraffic(WORLD, R, ControllerParams())
    if params is not None:
        st.co.jams = JamRule(st.co, params)
    ctrl = _Ctrl()
    ids = list(scene)
    pos = np.array([scene[r][0] for r in ids], float)
    for rid in ids:
        ctrl.paths[rid] = st.new_goal(rid, np.array([scene[rid][0], *scene[rid][1]], float), 0.0, 0.5)
    ctrl.set.clear()
    world = SimpleNamespace(ids=ids, keys=ids, sl=slice(0, len(ids)), tracks=tracks)
    code_of = {"navigating": 0, "reached": 1, "waiting": 2}
    codes = np.zeros(len(ids), np.int64)
    for k in range(int(until / 0.5) + 1):
        t = k * 0.5
        w = world if t >= 2.0 else SimpleNamespace(ids=[first], keys=[first], sl=slice(0, 1), tracks=tracks)
        p = pos if t >= 2.0 else pos[[ids.index(first)]]
        st.after_step(ctrl, w, t, p, SimpleNamespace(replan=()), codes, code_of)
    return st, ctrl


def test_a_robot_a_walker_holds_up_is_not_jammed():
    st, ctrl = _run(WALKERS, SCENE, "r009")
    jams = st.co.jams
    for_r009 = [r for r in SCENE if jams.aside(r) == "r009"]
    assert not for_r009, f"sent to a pocket for r009, whom the walker holds up: {for_r009}"
    assert not [k for k, _ in ctrl.set if k == "r009"], "r009 re-planned while the walker held it up"
    assert jams._track["r009"].held > 0     # its progress clock stood still while the walker was by


def test_without_the_walkers_the_same_robots_are_a_jam():
    """The scene's robots alone (no tracks): the rule acts for r009 as main did (a pocket or a restart)."""
    st, ctrl = _run(Tracks.empty(), SCENE, "r009")
    jams = st.co.jams
    acted = [r for r in SCENE if jams.aside(r) == "r009"] + [k for k, _ in ctrl.set if k == "r009"]
    assert acted
    assert getattr(jams, "walker_held", 0) == 0


def test_a_pocket_is_not_given_inside_a_walkers_way():
    """a jammed northbound on the warehouse's east floor with b still in its band; a walker 1.2 m east of
    them walks north: the way it sweeps holds the pocket 0.9 m east of b (the rule's first choice without
    tracks). With a ``near`` under the walker's gap to a and b (it holds neither up) b still steps aside,
    out of the way."""
    scene = {"a": ([37.5, 10.0], [[37.5, 16.0]]), "b": ([37.5, 10.7], [[37.5, 10.7]])}
    walker = Tracks(np.array([[38.7, 9.0]]), np.array([[0.0, 0.5]]), np.array([0.3]), ["w"])
    W = walker.pos[0] + np.linspace(0.0, 3.0, 13)[:, None] * walker.vel[0]   # where it walks in 3 s
    gap = lambda q: float((np.hypot(*(W - q).T) - 0.3 - R).min())   # noqa: E731
    near = min(gap(scene["a"][0]), gap(scene["b"][0])) - 0.05         # it holds neither a nor b up
    jp = JamParams(walkers=WalkerParams(near=near, horizon=3.0))
    pockets = {}
    for name, tracks in (("without", Tracks.empty()), ("with", walker)):
        st, ctrl = _run(tracks, scene, "a", until=7.0, params=jp)
        got = [p[-1] for k, p in ctrl.set if k == "b" and st.co.jams.aside("b") == "a"]
        assert got, f"b was not sent aside for a ({name} the walker)"
        pockets[name] = got[-1]
    assert gap(pockets["without"]) < 0.0, "the scene's first pocket should lie in the walker's way"
    assert gap(pockets["with"]) >= 0.15
