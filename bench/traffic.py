"""Fleet traffic (`lodestar bench traffic`): passages one robot wide, random goals, lifelong tasks.

(a) **One-shot** instances (`planning.traffic.instances`, robots r = 0.25 m at 0.5 m/s, predictive mode,
20 Hz, simulated time): the corridor swap (4 + 4), the two doors (16), the ring (6), and 25, 50 and 100
robots with seeded random starts and goals on the bundled warehouse, and 100 on the warehouse with 0.9 m
aisles of the lifelong part. Lodestar runs each with fleet
coordination on and (passage instances) off: success (all arrive, none collides), makespan and sum of
costs (sum of times to goal) [s], and the coordination's thread CPU time: per new goal (p99, max), in
total (new goals + every update of the run; ``coord_vs_lacam``: that total over LaCAM's solve), per
update (``update_mean_ms``, ``update_p99_ms`` in the JSON) and per simulated second of the run
(``coord_ms_per_sim_s``: comparable whatever the makespan).

Peers in the same run, on the same instances: ``pymapf``'s PIBT (Okumura et al., AIJ 2022) and LaCAM
(Okumura, AAAI 2023) on the **4-connected cells of the inflated map** at one robot diameter per cell (a
robot fills a cell, so MAPF's vertex and swap conflicts are our collisions). A coarse cell is free if a
robot's centre may stand somewhere in it; of the four half-cell offsets of the coarse grid the one with
the fewest free cells that keeps every start and goal in its own free cell is used (the tightest
honest grid: a 0.9 m corridor is then one cell wide where the offset allows). Their makespan and sum of
costs are converted to seconds at the robots' speed (steps x cell / speed); their solve time is the
thread CPU time of ``solve`` (pure Python; ours is thread CPU time too, so the shared machine's load
does not favour either; wall time is in the JSON).

(b) **Lifelong**: 10, 30 and 60 robots on the bundled warehouse and on a generated warehouse with 0.9 m
rack aisles (`planning.warehouse.generate_warehouse`, seed 1, three cross aisles: every aisle a
passage 5-15 m long), each robot getting
a new random goal (in the open, seeded, from its own random stream: robot k's n-th goal is the same
with coordination on and off, common random numbers) whenever it arrives, for ``--duration`` simulated seconds
(default 120; ``--full``: 1800), coordination on and off: tasks per minute, deadlocked robots (no
progress, i.e. 0.5 m closer to its goal or a task done, for 30 s; and the same not counting the time
in state ``waiting``, i.e. stuck rather than queued; the table's ``stalled`` column says who, for how long
and since when, ``stalls`` and ``stuck_at`` in the JSON also where), contacts (robot-robot and wall),
and the pockets the jam rule gave (``asides``,
`planning.traffic.jams`; ``released``: of them ended once the jammed robot had gone by, ``in_vain``: at
the rule's ``hold_time`` with it still there; JSON ``refused``: controller re-plans refused as detours,
`planning.traffic.repairs`). ``--obstacles K`` adds K moving obstacles (discs of 0.3 m, as
`bench.crowd`'s) walking the aisles back and forth (the demo's lanes on the bundled warehouse, the cross
aisles on the narrow one, all 2.5 m wide), both ways, never stopping, at ``--obstacle-speed`` (default
spread over 0.5-1.5 m/s, walking people; see `lifelong_obstacles` for what is and is not modelled,
docs/obstacles.md). Their contacts with robots are split into avoidable (the robot drove into the
obstacle) and unavoidable (it stood still, or no controller could have escaped the obstacle's last
straight run; `_obstacle_contacts`).

    lodestar bench traffic [--only oneshot|lifelong] [--robots 10,30,60] [--duration 120] [--full]
                           [--obstacles K] [--obstacle-speed LO[,HI]] [--maps warehouse,narrow]
                           [--json [PATH]]
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import replace
from typing import Any

import numpy as np

from bench._report import add_json_argument, emit, format_table
from planning.scenario import ObstacleSpec, RobotSpec, Scenario, load_scenario
from planning.simulate import SIM_STATES, run_scenarios
from planning.traffic.instances import (
    RADIUS,
    SPEED,
    corridor_swap,
    doors_crossing,
    random_points,
    ring_far_side,
    warehouse_random,
)

ONESHOT = {
    "corridor 4+4": corridor_swap,
    "doors 16": doors_crossing,
    "ring 6": ring_far_side,
    "warehouse 25": lambda: warehouse_random(25, seed=1),
    "warehouse 50": lambda: warehouse_random(50, seed=1),
    "warehouse 100": lambda: warehouse_random(100, seed=1),
    "narrow aisles 100": lambda: narrow_random(100, seed=1),
}
PASSAGE_INSTANCES = ("corridor 4+4", "doors 16", "ring 6")
PROGRESS_M, DEADLOCK_S = 0.5, 30.0
OBSTACLE_RADIUS, OBSTACLE_SPEED = 0.3, 0.5   # [m], [m/s]: bench.crowd's obstacles


def _xy(p) -> tuple[float, float]:
    return (float(p[0]), float(p[1]))


def narrow_random(n: int, seed: int) -> Scenario:
    """``n`` robots with random starts and goals on the lifelong narrow-aisle warehouse (one-shot)."""
    grid = lifelong_world("narrow")
    rng = np.random.default_rng(seed)
    s, g = random_points(grid, n, rng), random_points(grid, n, rng)
    robots = tuple(RobotSpec(f"r{k:03d}", _xy(s[k]), _xy(g[k]), SPEED, RADIUS)
                   for k in range(min(len(s), len(g))))
    return Scenario(f"traffic: {n} robots, random goals (0.9 m aisles)", grid, 0.05, 400.0, "predictive",
                    20.0, {}, robots)


# --------------------------------------------------------------------------- MAPF peer grid


def mapf_grid(sc: Scenario, cell: float | None = None):
    """The coarse 4-connected grid (see the module docstring) and each robot's (start, goal) cell as
    (row, col); None if no offset keeps starts and goals in distinct free cells."""
    from scipy import ndimage

    g = sc.grid
    cell = cell or 2 * RADIUS
    feasible = ~g.inflated(RADIUS)
    jj, ii = np.nonzero(feasible)
    pts = g.cells_to_world(np.column_stack([ii, jj]))
    best = None
    for ox in (0.0, cell / 2):
        for oy in (0.0, cell / 2):
            x0, y0 = g.origin[0] - ox, g.origin[1] - oy
            W = int(math.ceil((g.width * g.resolution + ox) / cell))
            H = int(math.ceil((g.height * g.resolution + oy) / cell))
            free = np.zeros((H, W), bool)
            ci = ((pts[:, 0] - x0) // cell).astype(int)
            cj = ((pts[:, 1] - y0) // cell).astype(int)
            free[cj, ci] = True

            def at(p, x0=x0, y0=y0):
                return (int((p[1] - y0) // cell), int((p[0] - x0) // cell))

            starts = [at(r.start) for r in sc.robots]
            goals = [at(r.goal) for r in sc.robots]
            if len(set(starts)) < len(starts) or len(set(goals)) < len(goals):
                continue
            if not all(free[c] for c in starts + goals):
                continue
            lab, _ = ndimage.label(free)
            if any(lab[s] != lab[t] for s, t in zip(starts, goals, strict=True)):
                continue
            if best is None or free.sum() < best[0].sum():
                best = (free, starts, goals)
    return best


def run_mapf(sc: Scenario, name: str, time_limit: float) -> dict[str, Any]:
    row = {"instance": name, "method": name_of(name)}
    try:
        import pymapf
    except ImportError:
        return {**row, "success": None, "note": "pymapf is not installed (the bench extra)"}
    got = mapf_grid(sc)
    if got is None:
        return {**row, "success": False, "note": "starts or goals share a coarse cell"}
    free, starts, goals = got
    grid = pymapf.GridMap((~free).astype(int))
    agents = [pymapf.Agent(r.id, s, t) for r, s, t in zip(sc.robots, starts, goals, strict=True)]
    problem = pymapf.MAPFProblem(grid, agents)
    solver = pymapf.PIBT(time_limit=time_limit) if name == "pibt" else pymapf.LaCAM(time_limit=time_limit)
    t0, c0 = time.perf_counter(), time.thread_time()
    sol = solver.solve(problem)
    cpu, wall = (time.thread_time() - c0) * 1e3, (time.perf_counter() - t0) * 1e3
    step_s = 2 * RADIUS / SPEED
    if sol is None:
        return {**row, "success": False, "solve_ms": cpu, "solve_wall_ms": wall}
    return {**row, "success": bool(sol.is_valid()), "makespan_s": sol.makespan * step_s,
            "soc_s": sol.sum_of_costs * step_s, "solve_ms": cpu, "solve_wall_ms": wall}


def name_of(method: str) -> str:
    return {"pibt": "pymapf PIBT", "lacam": "pymapf LaCAM"}.get(method, method)


# --------------------------------------------------------------------------- one-shot


def oneshot_rows(names: list[str], time_limit: float) -> list[dict[str, Any]]:
    from service.commands.warmup import _warm_traffic
    _warm_traffic()      # the coordinator's kernels, as the node's start-up does: no compile is counted
    rows = []
    for inst in names:
        made = ONESHOT[inst]()
        sc = made if isinstance(made, Scenario) else load_scenario(made)
        runs = [("lodestar", True)]
        if inst in PASSAGE_INSTANCES:
            runs.append(("lodestar, no coordination", False))
        for label, coord in runs:
            t0 = time.perf_counter()
            res = run_scenarios([sc], coordination=coord)[0]
            wall = time.perf_counter() - t0
            ttg = [m.time_to_goal for m in res.robots if m.time_to_goal is not None]
            row = {"instance": inst, "method": label, "robots": len(sc.robots),
                   "arrived": sum(m.reached for m in res.robots),
                   "collisions": sum(m.wall_collisions + m.robot_collisions for m in res.robots),
                   "success": res.success, "makespan_s": max(ttg) if len(ttg) == len(res.robots) else None,
                   "soc_s": float(sum(ttg)) if len(ttg) == len(res.robots) else None, "sim_wall_s": wall}
            co = res.coordination
            if co is not None:
                goal_ms, upd = co["goal_ms"], co["update_ms"]
                total = float(goal_ms.sum() + upd.sum())
                # per update and per simulated second of coordination: comparable whatever the makespan
                # (the coordinator is fed at the controller's rate, `rate_hz`, until the run ends)
                sim_s = len(upd) / sc.rate_hz if len(upd) else None
                row.update(goal_p99_ms=float(np.percentile(goal_ms, 99)), goal_max_ms=float(goal_ms.max()),
                           coord_total_ms=total, updates=len(upd),
                           update_mean_ms=float(upd.mean()) if len(upd) else None,
                           update_p99_ms=float(np.percentile(upd, 99)) if len(upd) else None,
                           coord_ms_per_sim_s=total / sim_s if sim_s else None, passages=co["passages"],
                           waited=co["waits"])
            rows.append(row)
        first = len(rows) - len(runs)
        for peer in ("pibt", "lacam"):
            r = run_mapf(sc, peer, time_limit)
            r["instance"], r["robots"] = inst, len(sc.robots)
            r["method"] = name_of(peer)
            rows.append(r)
        lacam = rows[-1].get("solve_ms")
        for row in rows[first:first + len(runs)]:   # the goal: coordination CPU below LaCAM's solve
            if row.get("coord_total_ms") is not None and lacam:
                row["coord_vs_lacam"] = row["coord_total_ms"] / lacam
    return rows


# --------------------------------------------------------------------------- lifelong


def lifelong_world(name: str):
    """The lifelong map: ``warehouse`` (bundled) or the narrow-aisle warehouse (any other name)."""
    return lifelong_map(name)[0]


def lifelong_map(name: str):
    """(grid, obstacle lanes) of a lifelong map: the demo's four lanes on the bundled warehouse, the
    generated warehouse's cross-aisle lanes on the narrow one (`planning.warehouse.Warehouse.lanes`)."""
    from planning.maps import load_map
    from planning.traffic.instances import WAREHOUSE
    from planning.warehouse import generate_warehouse
    from service.commands.demo import WAREHOUSE_LANES

    if name == "warehouse":
        return load_map(str(WAREHOUSE)), tuple(WAREHOUSE_LANES)
    w = generate_warehouse(1, aisle_width=0.9, cross_aisles=3)
    return w.grid, tuple(w.lanes)


def lifelong_obstacles(lanes, k: int, speed: float | tuple[float, float] = OBSTACLE_SPEED
                       ) -> tuple[ObstacleSpec, ...]:
    """``k`` moving obstacles (discs of 0.3 m) walking the aisles: obstacle j patrols lane j mod L back and
    forth, the second round of lanes the other way (as `bench.crowd`).

    ``speed`` [m/s]: one speed for all, or (lo, hi): the k speeds evenly spread over [lo, hi] (people walk
    0.5-1.5 m/s), obstacle j getting the j-th. Obstacles never stop: they turn at the lane's ends (the
    lanes are the maps' 2.5 m cross and end aisles; they never enter a 0.9 m rack aisle, where a parked
    forklift would be a blockage no coordinator passes: a map change, not a moving obstacle).
    `lifelong_run` moves each one's start along its lane clear of the robots' starts (`clear_start`).
    """
    if k and not lanes:
        raise ValueError("this map has no obstacle lanes")
    lo, hi = (float(speed), float(speed)) if np.isscalar(speed) else (float(speed[0]), float(speed[1]))
    if not (0 < lo <= hi and math.isfinite(hi)):
        raise ValueError(f"obstacle speed must be > 0 with lo <= hi, got {speed!r}")
    speeds = np.linspace(lo, hi, k) if k > 1 else np.full(k, lo)
    out = []
    for j in range(k):
        lane = lanes[j % len(lanes)]
        lane = lane if (j // len(lanes)) % 2 == 0 else lane[::-1]
        a, b = (tuple(map(float, q)) for q in lane)
        out.append(ObstacleSpec(f"o{j + 1}", OBSTACLE_RADIUS, waypoints=(a, b), speed=float(speeds[j]),
                                loop=True))
    return tuple(out)


def clear_start(o: ObstacleSpec, starts: np.ndarray, gap: float = 0.3) -> ObstacleSpec:
    """``o`` (a lane walker of `lifelong_obstacles`) starting at the first point of its lane, in 0.1 m
    steps, whose disc is ``gap`` [m] clear of every robot at ``starts`` (P, 2) [m]: so no run begins
    with a contact (a robot placed on a lane's end was struck at t = 0, counted "unavoidable"). From a
    point part-way along a -> b it walks on to b, then b <-> a as before. Unchanged if the lane's first
    point is clear (or no point is)."""
    if not len(starts) or len(o.waypoints) != 2 or o.start is not None:
        return o
    pa, pb = (np.asarray(w, float) for w in o.waypoints)
    steps = max(int(np.hypot(*(pb - pa)) / 0.1), 1)
    for s in np.linspace(0.0, 1.0, steps + 1):
        p = pa + s * (pb - pa)
        if np.hypot(*(np.asarray(starts, float) - p).T).min() > o.radius + RADIUS + gap:
            if s == 0.0:
                return o
            return replace(o, start=(float(p[0]), float(p[1])), waypoints=(o.waypoints[1], o.waypoints[0]))
    return o


class GoalStreams:
    """The lifelong runs' goals: one seeded random stream per robot (common random numbers).

    Robot k's n-th goal is the same draw whatever the other robots do, so the runs of a seed with
    coordination on and off give every robot the same tasks in the same order (one stream drawn in
    arrival order gave the two runs different goals, and moved the mean route per task by 0.3-1.1 %, as
    much as the gap being measured: docs/traffic-rounds.md, "Where coordination loses time on the open
    warehouse"). A draw within ``min_travel`` [m] of the robot is drawn again, up to 20 times.
    """

    def __init__(self, pool: np.ndarray, robot_ids: list[str], seed: int, min_travel: float = 3.0) -> None:
        self.pool = np.asarray(pool, float)
        self.min_travel = float(min_travel)
        self._rng = {rid: np.random.default_rng([seed, k]) for k, rid in enumerate(robot_ids)}

    def next(self, robot: str, pos: np.ndarray) -> np.ndarray:
        """Robot ``robot``'s next goal (x, y) [m, map frame], at ``pos`` now."""
        rng = self._rng[robot]
        for _ in range(20):
            g = self.pool[rng.integers(len(self.pool))]
            if math.hypot(*(g - pos)) > self.min_travel:
                break
        return g


def lifelong_run(grid, n: int, duration: float, coordination: bool, seed: int,
                 obstacles: tuple[ObstacleSpec, ...] = ()) -> dict[str, Any]:
    """One lifelong run: ``n`` robots, a new random goal on every arrival, ``duration`` simulated s, with
    ``obstacles`` (`lifelong_obstacles`). Returns the row's figures (see the module docstring)."""
    rng = np.random.default_rng(seed)
    starts = random_points(grid, n, rng)
    first = random_points(grid, n, rng)
    robots = tuple(RobotSpec(f"r{k:03d}", _xy(starts[k]), _xy(first[k]), SPEED, RADIUS) for k in range(n))
    obstacles = tuple(clear_start(o, starts) for o in obstacles)
    sc = Scenario(f"lifelong {n}", grid, 0.05, duration, "predictive", 20.0, {}, robots, obstacles)
    pool = random_points(grid, 400, np.random.default_rng(seed + 1), min_gap=0.5)
    goals: dict[str, list[tuple[float, np.ndarray]]] = {r.id: [(0.0, np.asarray(r.goal))] for r in robots}
    done: dict[str, int] = {r.id: 0 for r in robots}
    false_arrivals: dict[str, int] = {r.id: 0 for r in robots}
    done_t: list[float] = []
    draws = GoalStreams(pool, [r.id for r in robots], seed + 2)

    def retask(_q: int, rid: str, t: float, pos: np.ndarray):
        if math.hypot(*(goals[rid][-1][1] - pos)) > ARRIVED_M:
            # the controller said "reached" away from the task's goal (the end of a path the coordinator
            # gave it): not a task done; the same goal again (measured: robots released at their wait
            # point had been counted done and given a new goal, 42 "tasks" in the corridor test for 16)
            false_arrivals[rid] += 1
            return tuple(map(float, goals[rid][-1][1]))
        done[rid] += 1
        done_t.append(t)
        g = draws.next(rid, pos)
        goals[rid].append((t, g))
        return (float(g[0]), float(g[1]))

    t0 = time.perf_counter()
    res = run_scenarios([sc], coordination=coordination, retask=retask)[0]
    wall = time.perf_counter() - t0
    log = res.log
    dead = dead_nowait = 0
    stuck_at: list[dict[str, Any]] = []   # robots stuck outside a queue: who, since when, where
    stalls: list[dict[str, Any]] = []     # the same for the windows with waits included (deadlocked)
    waiting_code = SIM_STATES.index("waiting")
    stride = max(1, int(round(1.0 / sc.dt)))
    for q, rid in enumerate(log.robot_ids):
        ts = log.t[::stride]
        ps = log.pos[::stride, q]
        gl = goals[rid]
        gt = np.asarray([g[0] for g in gl])
        k = np.searchsorted(gt, ts, side="right") - 1
        gp = np.asarray([g[1] for g in gl])[k]
        d = np.hypot(*(ps - gp).T)
        waiting = log.state[::stride, q] == waiting_code
        last_t, ref, worst, worst_nw, nw, where, where_w = 0.0, d[0], 0.0, 0.0, 0.0, None, None
        for j in range(1, len(ts)):
            nw += 0.0 if waiting[j] else ts[j] - ts[j - 1]
            if k[j] != k[j - 1] or d[j] <= ref - PROGRESS_M:   # a task done, or 0.5 m closer
                if nw > worst_nw:
                    where = (float(last_t), _xy(ps[j - 1]))
                if ts[j] - last_t > worst:
                    where_w = (float(last_t), _xy(ps[j - 1]))
                worst, worst_nw = max(worst, ts[j] - last_t), max(worst_nw, nw)
                last_t, ref, nw = ts[j], d[j], 0.0
        if d[-1] > 0.3:
            if nw > worst_nw:
                where = (float(last_t), _xy(ps[-1]))
            if ts[-1] - last_t > worst:
                where_w = (float(last_t), _xy(ps[-1]))
            worst, worst_nw = max(worst, ts[-1] - last_t), max(worst_nw, nw)
        dead += worst > DEADLOCK_S
        dead_nowait += worst_nw > DEADLOCK_S
        if worst_nw > DEADLOCK_S and where is not None:
            stuck_at.append({"robot": rid, "since_s": where[0], "stuck_s": float(worst_nw),
                             "at": [round(v, 2) for v in where[1]]})
        if worst > DEADLOCK_S and where_w is not None:
            stalls.append({"robot": rid, "since_s": where_w[0], "stalled_s": float(worst),
                           "at": [round(v, 2) for v in where_w[1]]})
    tasks = sum(done.values())
    return {"robots": n, "coordination": coordination, "tasks": tasks,
            "tasks_per_min": tasks / (res.sim_time / 60.0) if res.sim_time else 0.0,
            "deadlocked": dead, "stuck_not_waiting": dead_nowait, "stuck_at": stuck_at, "stalls": stalls,
            "stalled": ", ".join(f"{s['robot']} {s['stalled_s']:.0f} s from {s['since_s']:.0f} s"
                                 for s in stalls) or "-",
            "robot_contacts": sum(m.robot_collisions for m in res.robots) // 2,
            "wall_contacts": sum(m.wall_collisions for m in res.robots),
            **_obstacle_contacts(sc, log),
            "min_tasks": min(done.values()), "false_arrivals": sum(false_arrivals.values()),
            "task_gaps_s": np.diff([0.0, *sorted(done_t), res.sim_time]).tolist(), "sim_s": res.sim_time,
            "wall_s": wall,
            "update_p99_ms": (float(np.percentile(res.coordination["update_ms"], 99))
                              if res.coordination else None),
            "goal_p99_ms": (float(np.percentile(res.coordination["goal_ms"], 99))
                            if res.coordination else None),
            "asides": res.coordination.get("asides") if res.coordination else None,
            "released": res.coordination.get("released") if res.coordination else None,
            "in_vain": res.coordination.get("in_vain") if res.coordination else None,
            "restarts": res.coordination.get("restarts") if res.coordination else None,
            "walker_held": res.coordination.get("walker_held") if res.coordination else None,
            "refused": res.coordination.get("refused") if res.coordination else None}


#: A task is done when the controller says "reached" within this of the task's goal [m] (its goal
#: tolerance is 0.1 m; the stall check below also counts 0.3 m as there).
ARRIVED_M = 0.3


#: A robot moving towards an obstacle faster than this [m/s] at a contact's onset drove into it.
DROVE_IN = 0.05


def robot_closing_speed(log, q: int, m: int, k: int) -> float:
    """How fast [m/s] robot ``q`` itself moved towards obstacle ``m`` over the samples k - 1 .. k + 1
    around the onset of their contact (`planning.metrics.obstacle_contacts`): the robot's velocity
    along the line from it to the obstacle's centre; <= 0 if it stood or backed away."""
    k0, k1 = max(k - 1, 0), min(k + 1, len(log.t) - 1)
    if k1 <= k0:
        return 0.0
    v = (log.pos[k1, q] - log.pos[k0, q]) / (log.t[k1] - log.t[k0])
    rel = log.track_pos[k, m] - log.pos[k, q]
    d = float(np.hypot(*rel))
    return float(v @ rel / d) if d > 1e-9 else float(np.hypot(*v))


def _obstacle_contacts(sc: Scenario, log) -> dict[str, int]:
    """Robot-obstacle contacts, avoidable or not: a robot that drove into the obstacle (moved towards it
    faster than `DROVE_IN` at the onset) could have avoided it, whatever the obstacle did; one struck
    while standing or backing away could not if it stood still (the obstacle drove into it) or no
    controller could have escaped the obstacle's last straight run (`bench.crowd.unavoidable`: the
    kinematic evasion bound, which ignores walls)."""
    from bench.crowd import unavoidable
    from planning.metrics import obstacle_contacts

    avoid = unavoid = 0
    for q, m, k in obstacle_contacts(log) if len(log.track_ids) else ():
        closing = robot_closing_speed(log, q, m, k)
        k0, k1 = max(k - 1, 0), min(k + 1, len(log.t) - 1)
        moved = float(np.hypot(*(log.pos[k1, q] - log.pos[k0, q]))) if k1 > k0 else 0.0
        still = k1 > k0 and moved <= DROVE_IN * (log.t[k1] - log.t[k0])
        if closing <= DROVE_IN and (still or unavoidable(log, q, m, k, sc.robots[q].max_speed)):
            unavoid += 1
        else:
            avoid += 1
    return {"obstacle_contacts": avoid, "obstacle_contacts_unavoidable": unavoid}


def lifelong_rows(sizes: list[int], duration: float, seed: int, obstacles: int = 0,
                  maps: tuple[str, ...] = ("warehouse", "narrow 0.9 m aisles"),
                  obstacle_speed: float | tuple[float, float] = OBSTACLE_SPEED) -> list[dict[str, Any]]:
    rows = []
    for world in maps:
        grid, lanes = lifelong_map(world)
        obs = lifelong_obstacles(lanes, obstacles, obstacle_speed)
        for n in sizes:
            for coord in (True, False):
                rows.append({"map": world, "obstacles": len(obs),
                             **lifelong_run(grid, n, duration, coord, seed, obs)})
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="lodestar bench traffic", description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", choices=("oneshot", "lifelong"), help="run one part only")
    ap.add_argument("--instances", default=",".join(ONESHOT),
                    help=f"one-shot instances, comma-separated (default all: {', '.join(ONESHOT)})")
    ap.add_argument("--robots", default="10,30,60", help="lifelong fleet sizes (default 10,30,60)")
    ap.add_argument("--duration", type=float, default=120.0, help="lifelong simulated seconds (default 120)")
    ap.add_argument("--full", action="store_true", help="lifelong runs of 30 simulated minutes")
    ap.add_argument("--obstacles", type=int, default=0,
                    help="lifelong: moving obstacles walking the aisles (default 0)")
    ap.add_argument("--obstacle-speed", default="0.5,1.5", metavar="LO[,HI]",
                    help="lifelong obstacles' speeds [m/s]: one, or a range the K obstacles are spread "
                         "over (default 0.5,1.5: walking people)")
    ap.add_argument("--maps", default="warehouse,narrow",
                    help="lifelong maps, comma-separated: warehouse, narrow (default both)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--time-limit", type=float, default=60.0, help="peers' solve budget [s] (default 60)")
    add_json_argument(ap)
    args = ap.parse_args(argv)
    names = [s.strip() for s in args.instances.split(",") if s.strip()]
    bad = [s for s in names if s not in ONESHOT]
    if bad:
        ap.error(f"unknown instance {bad[0]!r}; choose from {', '.join(ONESHOT)}")
    try:
        sizes = [int(s) for s in args.robots.split(",") if s.strip()]
    except ValueError:
        ap.error(f"--robots must be comma-separated integers, got {args.robots!r}")
    if any(n < 1 for n in sizes) or not (args.duration > 0):
        ap.error("--robots must be >= 1 and --duration > 0")
    if args.obstacles < 0:
        ap.error(f"--obstacles must be >= 0, got {args.obstacles}")
    try:
        ospeed = tuple(float(v) for v in args.obstacle_speed.split(","))
    except ValueError:
        ospeed = ()
    if (len(ospeed) not in (1, 2) or not all(math.isfinite(v) and v > 0 for v in ospeed)
            or ospeed[0] > ospeed[-1]):
        ap.error(f"--obstacle-speed must be LO or LO,HI in m/s (0 < LO <= HI), got {args.obstacle_speed!r}")
    ospeed = (ospeed[0], ospeed[-1])
    maps = [m.strip() for m in args.maps.split(",") if m.strip()]
    if not maps or any(m not in ("warehouse", "narrow") for m in maps):
        ap.error(f"--maps: choose from warehouse, narrow; got {args.maps!r}")
    maps = tuple("narrow 0.9 m aisles" if m == "narrow" else m for m in maps)
    duration = 1800.0 if args.full else args.duration
    out: dict[str, Any] = {"duration_s": duration}
    tables = []
    if args.only != "lifelong":
        rows = oneshot_rows(names, args.time_limit)
        out["oneshot"] = rows
        tables.append(format_table(rows, ["instance", "method", "robots", "success", "arrived", "collisions",
                                          "makespan_s", "soc_s", "solve_ms", "goal_p99_ms", "goal_max_ms",
                                          "coord_total_ms", "coord_vs_lacam", "updates", "update_mean_ms",
                                          "coord_ms_per_sim_s", "waited"],
                                   title="one-shot (lodestar: simulated; peers: MAPF, coarse cells)"))
    if args.only != "oneshot":
        rows = lifelong_rows(sizes, duration, args.seed, args.obstacles, maps, ospeed)
        out["lifelong"] = rows
        out["obstacle_speed"] = list(ospeed)
        tables.append(format_table(rows, ["map", "robots", "obstacles", "coordination", "tasks_per_min",
                                          "tasks", "min_tasks", "deadlocked", "stuck_not_waiting",
                                          "robot_contacts", "wall_contacts", "obstacle_contacts",
                                          "obstacle_contacts_unavoidable", "asides", "released", "in_vain",
                                          "goal_p99_ms",
                                          "update_p99_ms", "wall_s", "stalled"],
                                   title=f"lifelong tasks, {duration:.0f} simulated s"))
    emit(out, "\n\n".join(tables), args.json)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())



