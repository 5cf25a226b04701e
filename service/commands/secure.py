"""`lodestar secure init`: keys, certificates and Zenoh configs for a deployment with authentication,
access control and TLS (`service.secure`; docs/security.md).

    lodestar secure init /etc/lodestar --robots r1,r2,r3 --endpoint tls/fleet.example:7447
    lodestar serve --zenoh-config /etc/lodestar/router.json5
    lodestar controller --zenoh-config /etc/lodestar/controller.json5
    lodestar fleet --zenoh-config /etc/lodestar/robot-r1.json5 ...
"""

from __future__ import annotations

import argparse
import sys

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("secure", help="secure the Zenoh side: mutual TLS, users, access control",
                       description="Generate what a secured deployment needs (docs/security.md).")
    ssub = p.add_subparsers(dest="secure_command", metavar="ACTION")
    ssub.required = True
    init = ssub.add_parser(
        "init", help="write a CA, certificates, passwords and one Zenoh config per role",
        description="Write DIR/router.json5 (for lodestar serve --zenoh-config: TLS listener, users, access "
        "control), DIR/controller.json5 (extra workers), DIR/service.json5 and DIR/robot-{id}.json5 per "
        "robot. A robot may publish only its own pose and goal and hear only its own commands, path, status "
        "and plan; only controllers publish commands. Every role gets a client certificate signed by the "
        "local CA (mutual TLS; --no-mtls to leave it out). Secret files are written 0600.")
    init.add_argument("dir", metavar="DIR", help="directory to write (created 0700 if missing)")
    init.add_argument("--robots", default="", metavar="ID,ID,...",
                      help="robot ids, comma-separated: one identity (user, certificate, config) per robot")
    init.add_argument("--fleet", action="append", default=[], metavar="FLEET=ID,ID,...",
                      help="a batched fleet (one process for these robots: lodestar fleet --batched "
                      "--fleet-id FLEET): one identity for the fleet, allowed lodestar/poses/FLEET, "
                      "lodestar/cmds/FLEET and its robots' own keys; repeatable")
    init.add_argument("--endpoint", default="tls/127.0.0.1:7447", metavar="tls/HOST:PORT",
                      help="where clients reach the router; HOST goes into its certificate "
                      "(default tls/127.0.0.1:7447)")
    init.add_argument("--listen", default=None, metavar="tls/HOST:PORT",
                      help="where the router listens (default: the endpoint if HOST is an IP address, "
                      "else tls/0.0.0.0:PORT)")
    init.add_argument("--days", type=int, default=825, metavar="N",
                      help="validity of the router's and the clients' certificates [days] (default 825)")
    init.add_argument("--no-mtls", dest="mtls", action="store_false",
                      help="no client certificates (the router then trusts the password alone); by default "
                      "every role gets a certificate signed by the local CA and the router requires it")
    init.add_argument("--force", action="store_true", help="replace an existing bundle in DIR")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from service.secure import parse_fleets, write_bundle

    robots = [r.strip() for r in args.robots.split(",") if r.strip()]
    if args.days < 1:
        raise ValueError(f"--days must be >= 1, got {args.days}")
    b = write_bundle(args.dir, robots, fleets=parse_fleets(args.fleet), endpoint=args.endpoint,
                     listen=args.listen, days=args.days, mtls=args.mtls, force=args.force)
    certs = "client certificates per role (mutual TLS), " if b.mtls else "no client certificates, "
    print(f"lodestar secure: wrote {b.dir}: router.json5, controller.json5, service.json5, "
          f"{len(b.robots)} robot and {len(b.fleets)} fleet configs, {certs}CA and router certificate "
          f"({args.endpoint})", file=sys.stderr)
    print(f"  lodestar serve --zenoh-config {b.router}")
    print(f"  lodestar controller --zenoh-config {b.controller}")
    if b.robots:
        print(f"  lodestar fleet --zenoh-config {b.dir}/robot-ID.json5 ...")
    for fid, path in b.fleets.items():
        print(f"  lodestar fleet --zenoh-config {path} --batched --fleet-id {fid} ...")
    return 0
