"""Zenoh security for a Lodestar deployment: mutual TLS, user/password authentication, access control.

`write_bundle` writes what ``lodestar secure init DIR --robots r1,r2 [--fleet F=r3,r4]`` gives:

=====================  ======  ================================================================
file                   mode    what
=====================  ======  ================================================================
``ca.pem``             0644    the local certificate authority (every client trusts it)
``ca-key.pem``         0600    its private key (to sign more certificates; keep it offline)
``router-cert.pem``    0644    the router's TLS certificate (names: the endpoint's host,
                               ``localhost``, ``127.0.0.1``), signed by the CA
``router-key.pem``     0600    its private key
``users.txt``          0600    ``user:password`` lines the router checks (Zenoh ``usrpwd``)
``router.json5``       0644    for ``lodestar serve --zenoh-config`` (embedded router and
                               controller): TLS listener, the users file, access control
``controller.json5``   0600    for extra ``lodestar controller`` workers (client, user
                               ``controller``)
``service.json5``      0600    for a service that joins the router (``lodestar serve
                               --connect``; user ``service``)
``robot-{id}.json5``   0600    one per robot (client, user ``robot-{id}``)
``fleet-{id}.json5``   0600    one per batched fleet (client, user ``fleet-{id}``)
``clients/``           0700    ``{user}-cert.pem`` (0644) and ``{user}-key.pem`` (0600) per
                               role: its client certificate, common name = its user name
=====================  ======  ================================================================

The access-control rules (`access_control`) are enforced by the router on every
link (Zenoh 1.x ``access_control``: default deny; subjects by user name and,
with mutual TLS, the certificate's common name, both required):
controllers and the service may do anything under ``lodestar/**``; robot ``r``
may only

- publish ``lodestar/pose/r`` and ``lodestar/goal/r`` (ingress ``put``);
- subscribe ``lodestar/cmd/r``, ``lodestar/path/r``, ``lodestar/status/r`` and
  ``lodestar/plan/r`` (ingress ``declare_subscriber``, egress ``put``);
- watch the controllers' liveliness tokens ``lodestar/alive/controller/**`` (to
  follow only its owning worker, `clients.command_filter`).

A batched fleet ``F`` of robots ``R`` may do that for every robot of ``R``, and
publish ``lodestar/poses/F`` and its per-owner batches ``lodestar/poses/F/**``
(``lodestar/poses/F/[{group}/]{worker}``, `clients.owner_batches`), hear
``lodestar/cmds/F`` and obstacle tracks, and
declare the wildcard subscriptions a large fleet process makes (the router
still delivers only ``R``'s keys).

So a robot cannot command another robot (only controllers publish
``lodestar/cmd/*``), cannot publish another robot's pose or goal, cannot
inject obstacle tracks and cannot declare a controller token. Identity is the
Zenoh user name and, by default, a client certificate signed by the local CA
(mutual TLS: the router refuses a client without one); TLS keeps the password
and the traffic off the wire in clear.

Certificates are made with the ``cryptography`` package: an EC P-256 CA valid
ten years, the router's and the clients' certificates valid ``days`` (default 825). Pure
functions plus one writer.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
import secrets
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from clients import protocol as P  # noqa: N812 (the protocol namespace)
from clients.zenoh_config import RECONNECT

__all__ = ["FLEET_USER_PREFIX", "ROBOT_USER_PREFIX", "SecureBundle", "access_control", "parse_endpoint",
           "parse_fleets", "write_bundle"]

#: Zenoh user name of robot ``r``: ``robot-r``.
ROBOT_USER_PREFIX = "robot-"
#: Zenoh user name of batched fleet ``f`` (one process publishing ``lodestar/poses/f``): ``fleet-f``.
FLEET_USER_PREFIX = "fleet-"
CONTROLLER_USER = "controller"
SERVICE_USER = "service"
#: Every message kind Zenoh 1.x access control knows.
ALL_MESSAGES = ("put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
                "liveliness_token", "declare_liveliness_subscriber", "liveliness_query")


def parse_endpoint(endpoint: str) -> tuple[str, int]:
    """``(host, port)`` of a ``tls/HOST:PORT`` endpoint (IPv6 hosts in brackets).

    Raises
    ------
    ValueError
        If it is not a TLS endpoint with a host and a port in 1..65535.
    """
    proto, sep, rest = endpoint.partition("/")
    if proto != "tls" or not sep:
        raise ValueError(f"endpoint must look like tls/HOST:PORT, got {endpoint!r}")
    host, sep, port_s = rest.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port_s.isdigit() or not 0 < int(port_s) < 65536:
        raise ValueError(f"endpoint must look like tls/HOST:PORT with a port in 1..65535, got {endpoint!r}")
    return host, int(port_s)


def _is_ip(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return False
    return True


def _subject(sid: str, user: str, mtls: bool) -> dict[str, Any]:
    """A subject matched by user name and, with mutual TLS, also by the certificate's common name (Zenoh
    matches a subject when every field it lists matches: the password alone is not enough)."""
    sub: dict[str, Any] = {"id": sid, "usernames": [user]}
    if mtls:
        sub["cert_common_names"] = [user]
    return sub


def _robot_rules(rid: str, robots: Sequence[str], fleet: str | None) -> list[dict[str, Any]]:
    """The rules of robot ``rid`` (``robots`` = [rid]) or of batched fleet ``fleet`` holding ``robots``."""
    out = [k for r in robots for k in (P.pose_key(r), P.goal_key(r))]
    into = [k for r in robots for k in (P.cmd_key(r), P.path_key(r), P.status_key(r), P.plan_key(r))]
    matching = [*out, P.POSE_PREFIX + "/**", P.GOAL_PREFIX + "/**"]
    declare = list(into)
    if fleet is not None:
        # its batch for every worker, and one per owning worker (lodestar/poses/F/[{group}/]{worker})
        out += [P.poses_key(fleet), P.poses_key(fleet) + "/**"]
        into.append(P.cmds_key(fleet))
        matching.append(P.POSES_PREFIX + "/**")
        # a fleet of more than 16 robots subscribes the wildcards (clients.sim_robot.robot_keys); the router
        # still delivers only what the egress rule allows: its own robots' keys
        declare = [*into, P.CMD_SUB, P.PATH_SUB, P.STATUS_SUB, P.PLAN_SUB, P.TRACKS_SUB]
        into = [*into, P.TRACKS_PREFIX + "/**"]  # it may hear obstacle tracks (to draw them), never send one
    return [
        # what it publishes, and the controllers' subscriptions to it (``lodestar/pose/*``: a declaration is
        # allowed only if a rule's key includes the declared key; without them the robot's publishers see no
        # subscriber and send nothing)
        {"id": f"{rid}-publish", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
         "key_exprs": out},
        {"id": f"{rid}-publish-matching", "permission": "allow", "flows": ["egress"],
         "messages": ["declare_subscriber"], "key_exprs": matching},
        # what it hears
        {"id": f"{rid}-subscribe", "permission": "allow", "flows": ["ingress"],
         "messages": ["declare_subscriber"], "key_exprs": declare},
        {"id": f"{rid}-deliver", "permission": "allow", "flows": ["egress"], "messages": ["put"],
         "key_exprs": into},
    ]


def access_control(robots: Sequence[str], fleets: Mapping[str, Sequence[str]] | None = None, *,
                   mtls: bool = True) -> dict[str, Any]:
    """The router's ``access_control`` section (see the module docstring).

    Parameters
    ----------
    robots : sequence of str
        Robot ids, each its own identity ``robot-{id}``.
    fleets : mapping of str to sequence of str, optional
        Batched fleets: fleet id -> its robot ids, each fleet one identity ``fleet-{id}``.
    mtls : bool
        Subjects match the certificate's common name as well as the user name.
    """
    alive = [P.ALIVE_CONTROLLER_PREFIX + "/**"]
    rules: list[dict[str, Any]] = [
        {"id": "lodestar-all", "permission": "allow", "flows": ["ingress", "egress"],
         "messages": list(ALL_MESSAGES), "key_exprs": ["lodestar/**"]},
        # robots watch the controllers' tokens (and hear them) but may not declare one
        {"id": "watch-controllers", "permission": "allow", "flows": ["ingress"],
         "messages": ["declare_liveliness_subscriber", "liveliness_query"], "key_exprs": alive},
        {"id": "hear-controllers", "permission": "allow", "flows": ["egress"],
         "messages": ["liveliness_token", "reply"], "key_exprs": alive},
    ]
    subjects: list[dict[str, Any]] = [_subject("controller", CONTROLLER_USER, mtls),
                                      _subject("service", SERVICE_USER, mtls)]
    policies: list[dict[str, Any]] = [{"id": "controllers", "rules": ["lodestar-all"],
                                       "subjects": ["controller", "service"]}]
    members: list[tuple[str, str, list[str], str | None]] = \
        [(f"robot-{rid}", ROBOT_USER_PREFIX + rid, [rid], None) for rid in robots]
    members += [(f"fleet-{fid}", FLEET_USER_PREFIX + fid, list(ids), fid)
                for fid, ids in (fleets or {}).items()]
    for sid, user, ids, fleet in members:
        for rid in ids:
            P.check_id(rid)
        if fleet is not None:
            P.check_id(fleet, "fleet id")
        own = _robot_rules(sid, ids, fleet)
        rules += own
        subjects.append(_subject(sid, user, mtls))
        policies.append({"id": sid, "subjects": [sid],
                         "rules": [r["id"] for r in own] + ["watch-controllers", "hear-controllers"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


# --------------------------------------------------------------------------- certificates


def _ca(days: int = 3650) -> tuple[Any, Any]:
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "Lodestar local CA")])
    now = dt.datetime.now(dt.UTC)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                         content_commitment=False, key_encipherment=False,
                                         data_encipherment=False, key_agreement=False, encipher_only=False,
                                         decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .sign(key, hashes.SHA256()))
    return key, cert


def _leaf_cert(ca_key: Any, ca_cert: Any, common_name: str, days: int, *, hosts: Sequence[str] = (),
               server: bool = False) -> tuple[Any, Any]:
    """A key and a certificate signed by the CA: a router's (``server``: TLS server and client
    authentication, ``hosts`` as subject alternative names) or a client's (client authentication only, the
    role's user name as common name: the router's access control matches it, ``cert_common_names``)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    key = ec.generate_private_key(ec.SECP256R1())
    now = dt.datetime.now(dt.UTC)
    usage = [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH] if server \
        else [ExtendedKeyUsageOID.CLIENT_AUTH]
    b = (x509.CertificateBuilder()
         .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)]))
         .issuer_name(ca_cert.subject).public_key(key.public_key())
         .serial_number(x509.random_serial_number())
         .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=days))
         .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
         .add_extension(x509.ExtendedKeyUsage(usage), critical=False)
         .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
                        critical=False))
    if hosts:
        names: list[x509.GeneralName] = []
        for h in dict.fromkeys(hosts):
            names.append(x509.IPAddress(ipaddress.ip_address(h)) if _is_ip(h) else x509.DNSName(h))
        b = b.add_extension(x509.SubjectAlternativeName(names), critical=False)
    return key, b.sign(ca_key, hashes.SHA256())


def _pem_cert(cert: Any) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return cert.public_bytes(serialization.Encoding.PEM)


def _pem_key(key: Any) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


# --------------------------------------------------------------------------- files


@dataclass(frozen=True)
class SecureBundle:
    """What `write_bundle` wrote (absolute paths)."""

    dir: Path
    endpoint: str
    router: Path
    controller: Path
    service: Path
    robots: dict[str, Path]
    ca: Path
    fleets: dict[str, Path] = field(default_factory=dict)
    mtls: bool = True


def _write(path: Path, data: bytes | str, mode: int) -> None:
    """Write ``path`` created with ``mode`` (never readable by others in between)."""
    raw = data.encode() if isinstance(data, str) else data
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
    try:
        os.fchmod(fd, mode)
        os.write(fd, raw)
    finally:
        os.close(fd)


def _json5(doc: dict[str, Any], title: str) -> str:
    head = f"// {title}\n// Written by `lodestar secure init`; see docs/security.md.\n"
    return head + json.dumps(doc, indent=2) + "\n"


def _client_doc(endpoint: str, ca: Path, user: str, password: str,
                cert: tuple[Path, Path] | None) -> dict[str, Any]:
    tls: dict[str, Any] = {"root_ca_certificate": str(ca), "verify_name_on_connect": True}
    if cert is not None:  # mutual TLS: the client's own certificate and key
        tls.update({"enable_mtls": True, "connect_certificate": str(cert[0]),
                    "connect_private_key": str(cert[1])})
    return {
        "mode": "client",
        # reconnect quickly after a router restart (clients.zenoh_config.RECONNECT)
        "connect": {"endpoints": [endpoint], "retry": dict(RECONNECT)},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "link": {"tls": tls},
            "auth": {"usrpwd": {"user": user, "password": password}},
        },
    }


def parse_fleets(specs: Sequence[str]) -> dict[str, list[str]]:
    """``["east=r1,r2", "west=r3"]`` -> ``{"east": ["r1", "r2"], "west": ["r3"]}``.

    Raises
    ------
    ValueError
        On a spec without ``=``, a bad or repeated fleet id, or a fleet without robots.
    """
    out: dict[str, list[str]] = {}
    for spec in specs:
        fid, sep, rest = spec.partition("=")
        fid = fid.strip()
        ids = [r.strip() for r in rest.split(",") if r.strip()]
        if not sep or not ids:
            raise ValueError(f"--fleet must look like FLEET=ROBOT,ROBOT,..., got {spec!r}")
        try:
            P.check_id(fid, "fleet id")
        except P.ProtocolError as exc:
            raise ValueError(str(exc)) from None
        if fid in out:
            raise ValueError(f"fleet {fid!r} given twice")
        out[fid] = ids
    return out


def write_bundle(directory: str | os.PathLike[str], robots: Sequence[str] = (), *,
                 fleets: Mapping[str, Sequence[str]] | None = None, endpoint: str = "tls/127.0.0.1:7447",
                 listen: str | None = None, days: int = 825, mtls: bool = True,
                 force: bool = False) -> SecureBundle:
    """Write the keys, certificates and Zenoh configs of a secured deployment into ``directory``.

    Parameters
    ----------
    directory : path
        Created if missing (mode 0700).
    robots : sequence of str
        Robot ids (each gets a user ``robot-{id}`` and a ``robot-{id}.json5``).
    fleets : mapping of str to sequence of str, optional
        Batched fleets, fleet id -> robot ids (each gets a user ``fleet-{id}`` and a ``fleet-{id}.json5``:
        one process publishing ``lodestar/poses/{id}`` for those robots and hearing
        ``lodestar/cmds/{id}`` and their own keys).
    endpoint : str
        ``tls/HOST:PORT`` clients connect to; HOST goes into the router's certificate.
    listen : str, optional
        Where the router listens (default: the endpoint when HOST is an IP address, else
        ``tls/0.0.0.0:PORT``).
    days : int
        Validity of the router's and the clients' certificates [days].
    mtls : bool
        Mutual TLS (default): every role gets a client certificate signed by the CA (common name: its user
        name), the router refuses a client without one, and access control matches certificate and user.
    force : bool
        Overwrite an existing bundle (new CA, new passwords: every client needs its new file).

    Raises
    ------
    ValueError
        On a bad endpoint, robot or fleet id, a robot given twice, or an existing bundle without ``force``.
    """
    host, port = parse_endpoint(endpoint)
    ids = list(robots)
    fleets = {f: list(r) for f, r in (fleets or {}).items()}
    if not ids and not fleets:
        raise ValueError("give at least one robot id (--robots r1,r2,...) or a fleet (--fleet F=r1,r2)")
    every = ids + [r for f in fleets.values() for r in f]
    try:
        for rid in every:
            P.check_id(rid)
        for fid in fleets:
            P.check_id(fid, "fleet id")
    except P.ProtocolError as exc:
        raise ValueError(str(exc)) from None
    if len(set(every)) != len(every):
        raise ValueError("robot ids must be unique (in --robots and across --fleet)")
    if listen is not None:
        parse_endpoint(listen)
    d = Path(directory).resolve()
    d.mkdir(mode=0o700, parents=True, exist_ok=True)
    if (d / "router.json5").exists() and not force:
        raise ValueError(f"{d} already holds a bundle (router.json5); pass --force to replace it")
    ca_key, ca_cert = _ca()
    key, cert = _leaf_cert(ca_key, ca_cert, host, days, hosts=[host, "localhost", "127.0.0.1"], server=True)
    paths = {name: d / name for name in ("ca.pem", "ca-key.pem", "router-cert.pem", "router-key.pem",
                                         "users.txt")}
    _write(paths["ca.pem"], _pem_cert(ca_cert), 0o644)
    _write(paths["ca-key.pem"], _pem_key(ca_key), 0o600)
    _write(paths["router-cert.pem"], _pem_cert(cert), 0o644)
    _write(paths["router-key.pem"], _pem_key(key), 0o600)
    users = {CONTROLLER_USER: secrets.token_urlsafe(24), SERVICE_USER: secrets.token_urlsafe(24)}
    users.update({ROBOT_USER_PREFIX + rid: secrets.token_urlsafe(24) for rid in ids})
    users.update({FLEET_USER_PREFIX + fid: secrets.token_urlsafe(24) for fid in fleets})
    _write(paths["users.txt"], "".join(f"{u}:{p}\n" for u, p in users.items()), 0o600)
    client_certs: dict[str, tuple[Path, Path]] = {}
    if mtls:
        cdir = d / "clients"
        cdir.mkdir(mode=0o700, exist_ok=True)
        for user in users:
            ckey, ccert = _leaf_cert(ca_key, ca_cert, user, days)
            pair = client_certs[user] = (cdir / f"{user}-cert.pem", cdir / f"{user}-key.pem")
            _write(pair[0], _pem_cert(ccert), 0o644)
            _write(pair[1], _pem_key(ckey), 0o600)
    listen_ep = listen or (endpoint if _is_ip(host) else f"tls/0.0.0.0:{port}")
    tls: dict[str, Any] = {"listen_certificate": str(paths["router-cert.pem"]),
                           "listen_private_key": str(paths["router-key.pem"]),
                           "root_ca_certificate": str(paths["ca.pem"])}
    if mtls:  # clients must show a certificate signed by the CA
        tls["enable_mtls"] = True
    router = {
        "mode": "router",
        "listen": {"endpoints": [listen_ep]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"link": {"tls": tls}, "auth": {"usrpwd": {"dictionary_file": str(paths["users.txt"])}}},
        "access_control": access_control(ids, fleets, mtls=mtls),
    }
    _write(d / "router.json5", _json5(router, "Lodestar router (lodestar serve --zenoh-config, or lodestar "
                                              "router --zenoh-config)"), 0o644)
    ca = paths["ca.pem"]

    def client(path: Path, user: str, title: str) -> Path:
        doc = _client_doc(endpoint, ca, user, users[user], client_certs.get(user))
        _write(path, _json5(doc, title), 0o600)
        return path

    client(d / "controller.json5", CONTROLLER_USER, "Lodestar controller worker (lodestar controller "
                                                    "--zenoh-config)")
    client(d / "service.json5", SERVICE_USER, "Lodestar service joining the router (lodestar serve "
                                              "--connect)")
    robot_files = {rid: client(d / f"robot-{rid}.json5", ROBOT_USER_PREFIX + rid, f"Lodestar robot {rid}")
                   for rid in ids}
    fleet_files = {fid: client(d / f"fleet-{fid}.json5", FLEET_USER_PREFIX + fid,
                               f"Lodestar batched fleet {fid} (robots {', '.join(fleets[fid])})")
                   for fid in fleets}
    return SecureBundle(d, endpoint, d / "router.json5", d / "controller.json5", d / "service.json5",
                        robot_files, ca, fleet_files, mtls)
