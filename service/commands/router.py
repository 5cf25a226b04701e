"""`lodestar router`: a standalone Zenoh router, for deployments without ``zenohd``.

Workers (``lodestar controller --connect``), services (``lodestar serve --connect``) and fleets connect
to it as clients. It holds no Lodestar state: restart it and every client reconnects by itself (their
``connect/retry`` schedule, `clients.zenoh_config.RECONNECT`), re-declares its subscribers and liveliness
tokens, and the loop resumes (docs/operations.md, "Router restart"; ``lodestar bench failover --faults
router``). Several routers mesh with ``--connect`` (one per machine, docs/sharding.md).

    lodestar router                                         # tcp/127.0.0.1:7447
    lodestar router --listen tcp/0.0.0.0:7447 --connect tcp/other-host:7447
    lodestar router --zenoh-config /etc/lodestar/router.json5   # TLS, users, access control (secure init)
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "router", help="run a standalone Zenoh router (no zenohd needed)",
        description="Run a Zenoh router that Lodestar workers, services and fleets connect to as clients. "
        "Runs until interrupted (or --duration). Without --listen and --zenoh-config it listens on "
        "tcp/127.0.0.1:7447.")
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help="endpoint to listen on, repeatable (default tcp/127.0.0.1:7447, or the config "
                   "file's)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="another router to mesh with, repeatable")
    p.add_argument("--zenoh-config", default=None, metavar="FILE",
                   help="Zenoh JSON5 config file, e.g. router.json5 from lodestar secure init "
                   "(default: $LODESTAR_ZENOH_CONFIG); --listen/--connect override its endpoints")
    p.add_argument("--lease", type=float, default=1.0, metavar="S",
                   help="Zenoh lease the router announces [s]: clients drop a hung router after it "
                   "(default 1)")
    p.add_argument("--multicast", action="store_true", help="enable multicast scouting (off by default)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    import zenoh

    from clients.zenoh_config import DEFAULT_ENDPOINT, config_file_from_env, make_config

    if not args.lease > 0:
        raise ValueError(f"--lease must be > 0, got {args.lease}")
    if args.duration is not None and not args.duration > 0:
        raise ValueError(f"--duration must be > 0, got {args.duration}")
    cfg_file = args.zenoh_config or config_file_from_env()
    listen = args.listen or ([] if cfg_file else [DEFAULT_ENDPOINT])
    lease_ms = int(round(1000 * args.lease))
    conf = make_config("router", connect=args.connect or (), listen=listen, config_file=cfg_file,
                       multicast=args.multicast, extra={"transport/link/tx/lease": lease_ms})
    stop = threading.Event()
    old = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        try:
            session = zenoh.open(conf)
        except Exception as exc:  # zenoh raises ZError: a port in use, a bad certificate path ...
            print(f"lodestar router: error: cannot open the router: {exc}", file=sys.stderr)
            return 1
        with session:
            where = "on " + ",".join(listen) if listen else f"as {cfg_file} says"
            print(f"lodestar router {session.info.zid()}: listening {where}, lease {args.lease:g} s"
                  + (f", meshed with {','.join(args.connect)}" if args.connect else ""), flush=True)
            stop.wait(args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, old)
    print("lodestar router: stopped", flush=True)
    return 0
