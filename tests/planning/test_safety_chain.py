"""Robots nose to tail: the robot behind takes the pair's closing, so a chain stops from its front (with
``ControllerParams.safety_pair_responsibility``, off by default).

The contact rule of `planning.safety_lines.contact_bound` (Responsibility-Sensitive Safety's
responsibility, Shalev-Shwartz, Shammah, Shashua 2017). Cut from the walker run ``runw.py narrow 3 0 1800``
(60 robots, 8 walkers, no coordination; docs/obstacles.md "The twelve walker runs on the merged code, and
a robot chain's graze"): at 1716.55-1716.60 s r035 x r053, r022 x r035 and r012 x r053 touched (0.2-1.4 mm),
robots nose to tail in a 0.9 m aisle, the nearest walker 8 m away. r022 drove 1 cm behind r035 at
0.2 m/s, r024 and r008 behind r022; each pair's rule assumed the other kept its velocity and shared the
closing, so r035 could brake only by what r022's rule let it, and the chain closed on r053.
"""

from __future__ import annotations

import numpy as np
from _safety_replay import DT, RADIUS, replay  # tests/planning (on sys.path under pytest)

from planning.controller import ControllerParams

#: the rule is off by default (`ControllerParams.safety_pair_responsibility`); these scenes run it on
ON = ControllerParams(mode="predictive", safety_pair_responsibility=True)

#: every robot within 2.6 m of the chain at 1715.0 s (the safety stage's saved inputs): x, y [m], vx, vy
#: [m/s] measured, ux, uy [m/s] its command
SCENE = np.array([
    (13.657, 14.421, +0.222, +0.255, -0.172, -0.469),  # r008
    (15.943, 14.500, -0.061, +0.009, -0.008, -0.500),  # r012
    (14.206, 14.349, +0.155, -0.103, +0.455, +0.207),  # r022
    (13.151, 14.343, +0.282, -0.015, +0.446, +0.225),  # r024
    (16.427, 14.333, -0.044, -0.047, -0.419, +0.273),  # r026
    (14.694, 14.200, +0.188, +0.003, -0.008, +0.500),  # r035
    (16.937, 14.353, -0.046, +0.023, -0.454, -0.209),  # r044
    (15.437, 14.432, -0.045, +0.104, +0.057, -0.497),  # r053
])
NO_WALKERS = np.zeros((0, 4))


def _closest(traj: np.ndarray) -> tuple[float, int, int]:
    """The smallest distance between two robots' centres over a replay [m], and the pair."""
    d = traj[:, :, None, :] - traj[:, None, :, :]
    dist = np.hypot(d[..., 0], d[..., 1])
    n = traj.shape[1]
    dist[:, np.arange(n), np.arange(n)] = np.inf
    k = np.unravel_index(np.argmin(dist), dist.shape)
    return float(dist[k]), int(k[1]), int(k[2])


def test_the_chain_in_the_narrow_aisle_keeps_every_gap():
    traj, _ = replay(SCENE, NO_WALKERS, [], 3.0, accel=True, params=ON)
    closest, i, j = _closest(traj)
    assert closest > 2 * RADIUS, f"robots {i} and {j} touched: {closest - 2 * RADIUS:+.4f} m between discs"
    # the scene is the one that went wrong: r035 (row 5) drove on towards r053 (row 7), and with the rule off
    # (main's layer) they touch
    assert np.hypot(*(traj[:, 5] - traj[:, 7]).T).min() < 2 * RADIUS + 0.2
    off, _ = replay(SCENE, NO_WALKERS, [], 3.0, accel=True)
    assert _closest(off)[0] < 2 * RADIUS


def test_a_robot_nose_to_tail_behind_another_brakes_and_no_longer_drives_it_on():
    # r1 ahead stops (command 0); r0 1 cm behind it (the contact rule's margin) wants to drive on at
    # 0.5 m/s, both at v0 along the open floor north of the racks. The reciprocal rule let the leader brake
    # only as much as the follower's rule allowed (relative speed 0, free distance 0: not at all), and the
    # follower, keeping its share, drove it on at v0.
    gap = 0.01
    for v0 in (0.3, 0.5):
        scene = np.array([(10.0, 20.0, v0, 0.0, 0.5, 0.0),
                          (10.0 + 2 * RADIUS + gap, 20.0, v0, 0.0, 0.0, 0.0)])
        traj, _ = replay(scene, NO_WALKERS, [], 2.0, accel=True, params=ON)
        v_end = (traj[-1, :, 0] - traj[-2, :, 0]) / DT
        assert (v_end < 0.5 * v0).all(), f"from {v0} m/s: follower, leader at {v_end.round(3)} m/s after 2 s"
        assert _closest(traj)[0] > 2 * RADIUS


def test_the_contact_bound_by_role():
    from planning.safety_lines import LEAD_SPEED, contact_bound

    ab, dt, hold, alead, D = 0.65, 0.05, 0.05, 1.0, 0.02
    recip = contact_bound(0.3, -0.3, D, 0.5, ab, dt, hold, alead, True)  # head-on: shared, as before
    assert np.isclose(recip, 0.3 + 0.5 * (contact_bound(0.0, 0.0, D, 1.0, ab, dt, hold, alead, True) - 0.6))
    follow = contact_bound(0.3, 0.3, D, 0.5, ab, dt, hold, alead, True)
    # behind: no faster than the speed that stops within D plus the leader's braking distance at alead
    assert np.isclose(follow ** 2 / (2 * ab) + follow * hold, D + 0.3 ** 2 / (2 * alead))
    assert follow < 0.3  # at the leader's speed 2 cm behind is too close: brake
    assert contact_bound(-0.3, -0.3, 0.0, 0.5, ab, dt, hold, alead, True) == 0.0  # ahead: may stop, not back
    # off (the default): every pair shares the closing
    assert np.isclose(contact_bound(0.3, 0.3, D, 0.5, ab, dt, hold, alead, False),
                      0.3 + 0.5 * contact_bound(0.0, 0.0, D, 1.0, ab, dt, hold, alead, False))
    assert contact_bound(-0.3, -0.3, 0.0, 0.5, ab, dt, hold, alead, False) < 0.0
    # a robot pushed slower than LEAD_SPEED (at rest head-on in a one-lane aisle) still shares the closing
    slow = 0.5 * LEAD_SPEED
    assert contact_bound(-slow, -slow, 0.0, 0.5, ab, dt, hold, alead, True) < 0.0
    assert np.isclose(contact_bound(slow, slow, 0.0, 0.5, ab, dt, hold, alead, True), slow)


def test_two_robots_at_rest_head_on_still_get_past():
    # ``run.py narrow 1 1 0 1800`` (no walkers, coordination on) at 457 s: r039 and r011 at rest 1 cm apart,
    # each commanded through the other. A rule that let every robot ahead stop froze them (r039 116 s, r011
    # 67 s): the one ahead of the other's push may no longer be pushed back, and the pair's slide round each
    # other ended at rest. Below `LEAD_SPEED` the pair shares the closing as before, and they get past.
    scene = np.array([(28.904, 18.183, -0.019, -0.005, +0.438, -0.167),    # r039
                      (29.378, 17.992, +0.004, +0.054, -0.421, +0.223)])   # r011
    traj, _ = replay(scene, NO_WALKERS, [], 8.0, accel=True, params=ON)
    moved = np.hypot(*(traj[-1] - traj[0]).T)
    assert (moved > 1.0).all(), f"moved only {moved.round(2)} m in 8 s"
    assert _closest(traj)[0] > 2 * RADIUS


def test_the_walker_push_scene_stays_clear_with_the_rule_on():
    # tests/planning/test_safety_walker_push.py's scene (a walker catching r037 drives it at r043): the robot
    # ahead may stop, so the one behind, pushed by the walker, must have kept its distance
    from test_safety_walker_push import SCENE as PUSH
    from test_safety_walker_push import WALKERS

    traj, _ = replay(PUSH, WALKERS, ["o4", "o8"], 2.0, accel=False, params=ON)
    assert _closest(traj)[0] >= 2 * RADIUS
