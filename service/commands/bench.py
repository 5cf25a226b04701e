"""`lodestar bench NAME [ARGS...]`: run one of the benchmarks under ``bench/``.

Each benchmark module has ``main(argv) -> int`` and also runs as
``python -m bench.<module>``.
"""

from __future__ import annotations

import argparse
import importlib

#: benchmark name -> module under bench/
BENCHMARKS = {
    "movingai": ("bench.movingai", "plan every scenario of a MovingAI map against its optimal lengths"),
    "peers": ("bench.astar_peers", "lodestar's A* against pyastar2d, pathfinding and scipy Dijkstra"),
    "prune": ("bench.prune_quality", "raw against pruned paths: the paper's Tables 1-2, any-angle optimum"),
    "http": ("bench.http_load", "HTTP /plan throughput, latency and service overhead"),
    "controller": ("bench.controller_step", "time of one controller step for N robots x M tracks"),
    "loop": ("bench.zenoh_loop", "the live Zenoh loop: fleets of 10 to 1000 robots at 20 and 50 Hz"),
    "abuse": ("bench.abuse", "goal, fake-robot and garbage floods against a node while 4 real robots drive"),
    "failover": ("bench.failover", "a controller worker killed or hung while a sharded fleet drives"),
    "scale": ("bench.scale", "1-3 sharded controller workers, 1000-5000 robots: latency, CPU per robot"),
    "crowd": ("bench.crowd", "crowds of 10-100 robots in warehouses: collisions, arrival, delay, step time"),
    "traffic": ("bench.traffic", "passages one robot wide, random goals, lifelong tasks; PIBT, LaCAM peers"),
    "traffic-live": ("bench.traffic_live", "the traffic instances and lifelong tasks live over Zenoh, beside "
                     "the simulator"),
    "traffic-rebuild": ("bench.traffic_rebuild", "a new traffic leader's rebuild against one goal at a time"),
    "zenoh-subs": ("bench.zenoh_subs", "Zenoh: one wildcard pose subscriber against one per owned robot"),
    "wire": ("bench.wire", "protocol decode/encode against a plain msgspec Struct and the old json decoder"),
}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "bench",
        help="run a benchmark (see 'lodestar bench -h')",
        description="Benchmarks compare lodestar against a peer in the same run and print a table; "
        "--json writes machine-readable results.",
    )
    names = "; ".join(f"{k}: {v[1]}" for k, v in BENCHMARKS.items())
    p.add_argument("name", choices=sorted(BENCHMARKS), help=names)
    p.add_argument("args", nargs=argparse.REMAINDER, help="its own arguments (see -h)")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    module = importlib.import_module(BENCHMARKS[args.name][0])
    return int(module.main(args.args) or 0)
