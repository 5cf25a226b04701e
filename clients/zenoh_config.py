"""One Zenoh configuration builder for every Lodestar entry point.

`lodestar serve`, `lodestar controller`, fleets, simulated robots, benchmarks and
tests all build their `zenoh.Config` here (as zenoh-python's
``examples/common/common.py``, minus its bare ``except``): a mode, connect and
listen endpoints, an optional JSON5 file for anything else, and multicast
scouting *off* unless asked for, so processes find each other only through
explicit endpoints such as ``tcp/127.0.0.1:7447``.

Values given here override the file's. Every value is inserted as JSON text
(``insert_json5(key, json.dumps(value))``).

Examples
--------
>>> conf = make_config("client", connect=["tcp/127.0.0.1:7447"])
>>> conf.get_json("mode")
'"client"'
"""

from __future__ import annotations

import argparse
import json
import os
import socket
from collections.abc import Sequence
from typing import Any

import zenoh

__all__ = [
    "DEFAULT_ENDPOINT",
    "MODES",
    "add_zenoh_arguments",
    "config_from_args",
    "free_port",
    "make_config",
]

#: Where `lodestar serve` listens and everything else connects by default.
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
MODES = ("peer", "client", "router")


def make_config(
    mode: str = "peer",
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    config_file: str | os.PathLike[str] | None = None,
    multicast: bool = False,
    *,
    extra: dict[str, Any] | None = None,
) -> zenoh.Config:
    """Build a `zenoh.Config`.

    Parameters
    ----------
    mode : {"peer", "client", "router"}
        Zenoh session mode. A client talks only through the router(s) it connects
        to; two peers that only connect to a router do not hear each other unless
        they also listen.
    connect, listen : sequence of str
        Zenoh endpoints, e.g. ``"tcp/127.0.0.1:7447"``. Empty: keep the file's
        (or Zenoh's default).
    config_file : path, optional
        A Zenoh JSON5 configuration file loaded first.
    multicast : bool
        Enable multicast scouting (off by default: explicit endpoints only).
    extra : dict, optional
        More ``key -> value`` pairs (Zenoh config paths such as
        ``"transport/link/tx/lease"``), inserted last.

    Returns
    -------
    zenoh.Config

    Raises
    ------
    ValueError
        On an unknown mode, or a file or value Zenoh rejects (the message names it).
    """
    if mode not in MODES:
        raise ValueError(f"unknown Zenoh mode {mode!r}: expected one of {', '.join(MODES)}")
    if config_file is not None:
        try:
            conf = zenoh.Config.from_file(os.fspath(config_file))
        except Exception as exc:  # zenoh raises ZError or a plain Exception
            raise ValueError(f"cannot read Zenoh config file {os.fspath(config_file)!r}: {exc}") from exc
    else:
        conf = zenoh.Config()
    items: list[tuple[str, Any]] = [("mode", mode), ("scouting/multicast/enabled", bool(multicast))]
    if connect:
        items.append(("connect/endpoints", list(connect)))
    if listen:
        items.append(("listen/endpoints", list(listen)))
    items += list((extra or {}).items())
    for key, value in items:
        try:
            conf.insert_json5(key, json.dumps(value))
        except Exception as exc:
            raise ValueError(f"bad Zenoh setting {key} = {value!r}: {exc}") from exc
    return conf


def add_zenoh_arguments(parser: argparse.ArgumentParser, *, default_mode: str = "client",
                        default_connect: Sequence[str] = (DEFAULT_ENDPOINT,)) -> None:
    """Add ``--mode/--connect/--listen/--zenoh-config/--multicast`` to ``parser``."""
    g = parser.add_argument_group("Zenoh")
    g.add_argument("--mode", choices=MODES, default=None,
                   help=f"Zenoh session mode (default: {default_mode})")
    g.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to, repeatable (default: "
                   f"{', '.join(default_connect) or 'none'})")
    g.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on, repeatable")
    g.add_argument("--zenoh-config", default=None, metavar="FILE", help="Zenoh JSON5 config file")
    g.add_argument("--multicast", action="store_true", help="enable multicast scouting (off by default)")
    parser.set_defaults(_zenoh_default_mode=default_mode, _zenoh_default_connect=list(default_connect))


def config_from_args(args: argparse.Namespace) -> zenoh.Config:
    """The `zenoh.Config` for arguments added by `add_zenoh_arguments`."""
    connect = args.connect
    if connect is None and not args.listen and args.zenoh_config is None:
        connect = getattr(args, "_zenoh_default_connect", [DEFAULT_ENDPOINT])
    return make_config(args.mode or getattr(args, "_zenoh_default_mode", "client"), connect=connect or (),
                       listen=args.listen or (), config_file=args.zenoh_config, multicast=args.multicast)


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on ``host`` right now (for tests and local demos)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])
