"""A robot driven at a wall by a simulated controller worker that stalls: the shared driver of the
per-robot and batched command-horizon tests (`test_command_horizon.py`, `test_batched_horizon.py`).

The worker ticks every `DT`, answers the pose a hop old with the wall rule's speed (`planning.safety.
wall_speed`) and its horizon (`planning.safety.command_horizon`), and, while stalled, sends nothing; the
command of the tick a stall caught midway arrives when the stall ends. Only the encoding of a command and the
key it arrives on differ between the two tests (``encode``, ``key``).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable

import numpy as np

from clients.sim_robot import SimFleet
from planning.safety import command_horizon, wall_speed

DT = 0.05         # controller period [s]
STEP = 0.01       # robot cycle [s]
HOP = 0.01        # pose to node, and command compute + hop to the robot [s]
DELAY = 0.025     # the node's command_delay_s (the hop and half a robot cycle), budgeted in the age

#: ``encode(t, cmd, seq, pose_t, hold_s, brake) -> payload``: one tick's command for robot 0 on the wire.
Encode = Callable[[float, float, int, float, float, float], bytes]


def drive_at_wall(fleet: SimFleet, encode: Encode, key: str, *, max_accel: float, stall_at: float,
                  stall_for: float, wall_x: float = 3.0, v_max: float = 1.0, t_end: float = 5.0) -> float:
    """Least free distance [m] between robot 0's centre and the wall at ``x = wall_x`` over the run (the
    disc's radius and gap are left out: the rule keeps this >= 0). The worker stalls from ``stall_at`` for
    ``stall_for`` seconds of simulated time."""
    k_tick, pending, stamps, xs, vs = 1, [], [], [], []
    last, last_t, seq, least = v_max, 0.0, 0, math.inf
    wall0 = 1000.0
    fleet.commands[0] = (v_max, 0.0, 0.0, 0.0)
    fleet.last_cmd[0] = 0.0
    fleet.velocities[0] = (v_max, 0.0)
    for k in range(int(t_end / STEP)):
        t = k * STEP
        fleet.step(now=t, wall=wall0 + t)
        stamps.append(wall0 + t)
        xs.append(float(fleet.positions[0, 0]))
        vs.append(float(fleet.velocities[0, 0]))
        least = min(least, wall_x - float(fleet.positions[0, 0]))
        tick = k_tick * DT
        if t + 1e-9 >= tick:
            k_tick += 1
            stalled = stall_at <= tick < stall_at + stall_for
            first = stalled and tick - stall_at < DT - 1e-9   # the tick the stall caught midway
            if not stalled or first:
                j = bisect.bisect_right(stamps, wall0 + tick - HOP + 1e-9) - 1   # the pose a hop old
                stamp, x, v = stamps[j], xs[j], vs[j]
                age = (wall0 + tick) - stamp + DELAY               # the node's _pose_ages
                b = float(wall_speed(wall_x - x, max_accel, DT, age))
                # the step's reference (`planning.control.pipeline.velocity_reference`): the last command
                # while fresh and near the measurement, else the measurement; one tick of acceleration from
                # it is hard, the walls next (least-violating within it)
                fresh = tick - last_t <= 4 * DT + 1e-9 and abs(last - v) <= 3 * max_accel * DT + 1e-9
                ref = last if fresh else v
                last = cmd = float(np.clip(min(v_max, b), ref - max_accel * DT, ref + max_accel * DT))
                last_t = tick
                hold_s, brake = command_horizon(DT, max_accel, age)
                seq += 1
                at = (stall_at + stall_for if first else tick) + HOP
                pending.append((at, encode(wall0 + tick, cmd, seq, stamp, float(hold_s), float(brake))))
        for at, payload in [p for p in pending if p[0] <= t + STEP - 1e-9]:
            pending.remove((at, payload))
            fleet._decode_command(key, payload, at, wall0 + at)
    return least
