"""One Zenoh configuration builder for every Lodestar entry point.

`lodestar serve`, `lodestar controller`, fleets, simulated robots, benchmarks and
tests all build their `zenoh.Config` here (as zenoh-python's
``examples/common/common.py``, minus its bare ``except``): a mode, connect and
listen endpoints, an optional JSON5 file for anything else, and multicast
scouting *off* unless asked for, so processes find each other only through
explicit endpoints such as ``tcp/127.0.0.1:7447``, and a quick reconnection
schedule (`RECONNECT`) so clients are back within a second of a router restart.

Values given here override the file's. Every value is inserted as JSON text
(``insert_json5(key, json.dumps(value))``). Every command that opens a session
takes ``--zenoh-config FILE``, or the file named by ``LODESTAR_ZENOH_CONFIG``
(`config_file_from_env`), e.g. a file written by ``lodestar secure init``.
`node_config` is the controller node's rule (client of ``--connect``, router
on ``--listen``, else what the file says).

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
    "CONFIG_ENV",
    "DEFAULT_ENDPOINT",
    "MODES",
    "RECONNECT",
    "add_zenoh_arguments",
    "config_file_from_env",
    "config_from_args",
    "free_port",
    "make_config",
    "node_config",
]

#: Where `lodestar serve` listens and everything else connects by default.
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
MODES = ("peer", "client", "router")
#: The environment variable naming a Zenoh config file (the default of every ``--zenoh-config``).
CONFIG_ENV = "LODESTAR_ZENOH_CONFIG"
#: ``connect/retry`` unless a config file sets its own: after a lost router, try again after 0.1 s, then
#: doubling up to 1 s. Zenoh's own schedule grows to several seconds, so a router down for 3.5 s came
#: back to its clients 3.5 s *after* its restart; with this one within 10 ms (docs/operations.md).
RECONNECT = {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2.0}


def config_file_from_env() -> str | None:
    """The file named by ``LODESTAR_ZENOH_CONFIG`` (None when unset or empty)."""
    return os.environ.get(CONFIG_ENV) or None


def make_config(
    mode: str | None = "peer",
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
    mode : {"peer", "client", "router"} or None
        Zenoh session mode. A client talks only through the router(s) it connects
        to; two peers that only connect to a router do not hear each other unless
        they also listen. None: the file's (peer without a file).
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
    if mode is not None and mode not in MODES:
        raise ValueError(f"unknown Zenoh mode {mode!r}: expected one of {', '.join(MODES)}")
    if config_file is not None:
        try:
            conf = zenoh.Config.from_file(os.fspath(config_file))
        except Exception as exc:  # zenoh raises ZError or a plain Exception
            raise ValueError(f"cannot read Zenoh config file {os.fspath(config_file)!r}: {exc}") from exc
    else:
        conf = zenoh.Config()
    items: list[tuple[str, Any]] = [("scouting/multicast/enabled", bool(multicast))]
    if conf.get_json("connect/retry") == "null":
        items.append(("connect/retry", RECONNECT))
    if mode is not None or config_file is None:
        items.insert(0, ("mode", mode or "peer"))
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
    g.add_argument("--zenoh-config", default=None, metavar="FILE",
                   help=f"Zenoh JSON5 config file, e.g. from lodestar secure init (default: ${CONFIG_ENV}); "
                   "--mode/--connect/--listen override its values")
    g.add_argument("--multicast", action="store_true", help="enable multicast scouting (off by default)")
    parser.set_defaults(_zenoh_default_mode=default_mode, _zenoh_default_connect=list(default_connect))


def config_from_args(args: argparse.Namespace) -> zenoh.Config:
    """The `zenoh.Config` for arguments added by `add_zenoh_arguments`.

    With a config file (``--zenoh-config`` or ``LODESTAR_ZENOH_CONFIG``) its mode
    and endpoints hold unless flags are given; without one, the defaults of
    `add_zenoh_arguments` apply.
    """
    cfg_file = args.zenoh_config or config_file_from_env()
    connect = args.connect
    if connect is None and not args.listen and cfg_file is None:
        connect = getattr(args, "_zenoh_default_connect", [DEFAULT_ENDPOINT])
    mode = args.mode or (None if cfg_file else getattr(args, "_zenoh_default_mode", "client"))
    return make_config(mode, connect=connect or (), listen=args.listen or (), config_file=cfg_file,
                       multicast=args.multicast)


def node_config(connect: Sequence[str] = (), listen: Sequence[str] = (),
                config_file: str | os.PathLike[str] | None = None, *,
                extra: dict[str, Any] | None = None) -> zenoh.Config:
    """The controller node's `zenoh.Config` (``lodestar serve`` and ``lodestar controller``).

    A client of ``connect`` if given; else a router listening on ``listen`` if
    given; else, with a config file, the file's mode and endpoints (a file from
    ``lodestar secure init``: ``router.json5`` listens on TLS, ``controller.json5``
    connects to it); else a router on `DEFAULT_ENDPOINT`. ``extra`` as in `make_config`.
    """
    if connect:
        return make_config("client", connect=connect, config_file=config_file, extra=extra)
    if listen or config_file is None:
        return make_config("router", listen=listen or [DEFAULT_ENDPOINT], config_file=config_file,
                           extra=extra)
    return make_config(None, config_file=config_file, extra=extra)


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on ``host`` right now (for tests and local demos)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])
