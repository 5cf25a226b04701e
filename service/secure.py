"""Zenoh security for a Lodestar deployment: user/password authentication, access control and TLS.

`write_bundle` writes what ``lodestar secure init DIR --robots r1,r2`` gives:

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
=====================  ======  ================================================================

The access-control rules (`access_control`) are enforced by the router on every
link (Zenoh 1.x ``access_control``: default deny; subjects by username):
controllers and the service may do anything under ``lodestar/**``; robot ``r``
may only

- publish ``lodestar/pose/r`` and ``lodestar/goal/r`` (ingress ``put``);
- subscribe ``lodestar/cmd/r``, ``lodestar/path/r``, ``lodestar/status/r`` and
  ``lodestar/plan/r`` (ingress ``declare_subscriber``, egress ``put``);
- watch the controllers' liveliness tokens ``lodestar/alive/controller/**`` (to
  follow only its owning worker, `clients.command_filter`).

So a robot cannot command another robot (only controllers publish
``lodestar/cmd/*``), cannot publish another robot's pose or goal, cannot
inject obstacle tracks and cannot declare a controller token. Identity is the
Zenoh user name; TLS (server authentication with the local CA) keeps the
password and the traffic off the wire in clear.

Certificates are made with the ``cryptography`` package: an EC P-256 CA valid
ten years, the router's certificate valid ``days`` (default 825). Pure
functions plus one writer; no Zenoh import.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
import secrets
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from clients import protocol as P  # noqa: N812 (the protocol namespace)

__all__ = ["ROBOT_USER_PREFIX", "SecureBundle", "access_control", "parse_endpoint", "write_bundle"]

#: Zenoh user name of robot ``r``: ``robot-r``.
ROBOT_USER_PREFIX = "robot-"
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


def access_control(robots: Sequence[str]) -> dict[str, Any]:
    """The router's ``access_control`` section for ``robots`` (see the module docstring)."""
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
    subjects: list[dict[str, Any]] = [{"id": "controllers", "usernames": [CONTROLLER_USER, SERVICE_USER]}]
    policies: list[dict[str, Any]] = [{"id": "controllers", "rules": ["lodestar-all"],
                                       "subjects": ["controllers"]}]
    for rid in robots:
        P.check_id(rid)
        out = [P.pose_key(rid), P.goal_key(rid)]
        into = [P.cmd_key(rid), P.path_key(rid), P.status_key(rid), f"lodestar/plan/{rid}"]
        own = [
            # what it publishes, and the controllers' subscriptions to it (``lodestar/pose/*``: a
            # declaration is allowed only if a rule's key includes the declared key; without them the
            # robot's publishers see no subscriber and send nothing)
            {"id": f"{rid}-publish", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
             "key_exprs": out},
            {"id": f"{rid}-publish-matching", "permission": "allow", "flows": ["egress"],
             "messages": ["declare_subscriber"], "key_exprs": [*out, P.POSE_PREFIX + "/**",
                                                               P.GOAL_PREFIX + "/**"]},
            # what it hears
            {"id": f"{rid}-subscribe", "permission": "allow", "flows": ["ingress"],
             "messages": ["declare_subscriber"], "key_exprs": into},
            {"id": f"{rid}-deliver", "permission": "allow", "flows": ["egress"], "messages": ["put"],
             "key_exprs": into},
        ]
        rules += own
        subjects.append({"id": f"robot-{rid}", "usernames": [ROBOT_USER_PREFIX + rid]})
        policies.append({"id": f"robot-{rid}", "subjects": [f"robot-{rid}"],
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


def _server_cert(ca_key: Any, ca_cert: Any, hosts: Sequence[str], days: int) -> tuple[Any, Any]:
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    key = ec.generate_private_key(ec.SECP256R1())
    names: list[x509.GeneralName] = []
    for h in dict.fromkeys(hosts):
        names.append(x509.IPAddress(ipaddress.ip_address(h)) if _is_ip(h) else x509.DNSName(h))
    now = dt.datetime.now(dt.UTC)
    cert = (x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, hosts[0])]))
            .issuer_name(ca_cert.subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.SubjectAlternativeName(names), critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH]), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
                           critical=False)
            .sign(ca_key, hashes.SHA256()))
    return key, cert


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


def _client_doc(endpoint: str, ca: Path, user: str, password: str) -> dict[str, Any]:
    return {
        "mode": "client",
        "connect": {"endpoints": [endpoint]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "link": {"tls": {"root_ca_certificate": str(ca), "verify_name_on_connect": True}},
            "auth": {"usrpwd": {"user": user, "password": password}},
        },
    }


def write_bundle(directory: str | os.PathLike[str], robots: Sequence[str], *,
                 endpoint: str = "tls/127.0.0.1:7447", listen: str | None = None, days: int = 825,
                 force: bool = False) -> SecureBundle:
    """Write the keys, certificates and Zenoh configs of a secured deployment into ``directory``.

    Parameters
    ----------
    directory : path
        Created if missing (mode 0700).
    robots : sequence of str
        Robot ids (each gets a user ``robot-{id}`` and a ``robot-{id}.json5``).
    endpoint : str
        ``tls/HOST:PORT`` clients connect to; HOST goes into the router's certificate.
    listen : str, optional
        Where the router listens (default: the endpoint when HOST is an IP address, else
        ``tls/0.0.0.0:PORT``).
    days : int
        Validity of the router's certificate [days].
    force : bool
        Overwrite an existing bundle (new CA, new passwords: every client needs its new file).

    Raises
    ------
    ValueError
        On a bad endpoint, robot id, duplicate robot, or an existing bundle without ``force``.
    """
    host, port = parse_endpoint(endpoint)
    ids = list(robots)
    if not ids:
        raise ValueError("give at least one robot id (--robots r1,r2,...)")
    for rid in ids:
        P.check_id(rid)
    if len(set(ids)) != len(ids):
        raise ValueError("robot ids must be unique")
    if listen is not None:
        parse_endpoint(listen)
    d = Path(directory).resolve()
    d.mkdir(mode=0o700, parents=True, exist_ok=True)
    if (d / "router.json5").exists() and not force:
        raise ValueError(f"{d} already holds a bundle (router.json5); pass --force to replace it")
    ca_key, ca_cert = _ca()
    key, cert = _server_cert(ca_key, ca_cert, [host, "localhost", "127.0.0.1"], days)
    paths = {name: d / name for name in ("ca.pem", "ca-key.pem", "router-cert.pem", "router-key.pem",
                                         "users.txt")}
    _write(paths["ca.pem"], _pem_cert(ca_cert), 0o644)
    _write(paths["ca-key.pem"], _pem_key(ca_key), 0o600)
    _write(paths["router-cert.pem"], _pem_cert(cert), 0o644)
    _write(paths["router-key.pem"], _pem_key(key), 0o600)
    users = {CONTROLLER_USER: secrets.token_urlsafe(24), SERVICE_USER: secrets.token_urlsafe(24)}
    users.update({ROBOT_USER_PREFIX + rid: secrets.token_urlsafe(24) for rid in ids})
    _write(paths["users.txt"], "".join(f"{u}:{p}\n" for u, p in users.items()), 0o600)
    listen_ep = listen or (endpoint if _is_ip(host) else f"tls/0.0.0.0:{port}")
    router = {
        "mode": "router",
        "listen": {"endpoints": [listen_ep]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "link": {"tls": {"listen_certificate": str(paths["router-cert.pem"]),
                             "listen_private_key": str(paths["router-key.pem"]),
                             "root_ca_certificate": str(paths["ca.pem"])}},
            "auth": {"usrpwd": {"dictionary_file": str(paths["users.txt"])}},
        },
        "access_control": access_control(ids),
    }
    _write(d / "router.json5", _json5(router, "Lodestar router (lodestar serve --zenoh-config)"), 0o644)
    ca = paths["ca.pem"]
    _write(d / "controller.json5", _json5(_client_doc(endpoint, ca, CONTROLLER_USER, users[CONTROLLER_USER]),
                                          "Lodestar controller worker (lodestar controller --zenoh-config)"),
           0o600)
    _write(d / "service.json5", _json5(_client_doc(endpoint, ca, SERVICE_USER, users[SERVICE_USER]),
                                       "Lodestar service joining the router (lodestar serve --connect)"),
           0o600)
    robot_files = {}
    for rid in ids:
        p = robot_files[rid] = d / f"robot-{rid}.json5"
        user = ROBOT_USER_PREFIX + rid
        _write(p, _json5(_client_doc(endpoint, ca, user, users[user]), f"Lodestar robot {rid}"), 0o600)
    return SecureBundle(d, endpoint, d / "router.json5", d / "controller.json5", d / "service.json5",
                        robot_files, ca)
