"""The secured Zenoh side on loopback: `lodestar secure init` files, passwords, access control and TLS.

Before `service.secure`, anyone who reached the router was trusted: a client publishing
``lodestar/cmd/robot1`` moved the robot, any client could publish any robot's pose or goal. Each test
has a positive control (the allowed message does arrive), so a rule that blocked everything would fail.
"""

from __future__ import annotations

import json
import os
import stat
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
import zenoh
from prometheus_client import CollectorRegistry

from clients import protocol as P  # noqa: N812
from clients.fleet import FleetTask, run_fleet
from clients.sim_robot import SimRobot
from clients.zenoh_config import free_port
from service.cli import main as cli_main
from service.node import ControllerNode, NodeOptions

sys.path.insert(0, str(Path(__file__).parent))
from _node_env import small_grid, wait_for  # noqa: E402

pytestmark = pytest.mark.timeout(90)


@pytest.fixture
def bundle(tmp_path):
    """``lodestar secure init`` for robots r1, r2 on a free loopback TLS port; the router open on it."""
    endpoint = f"tls/127.0.0.1:{free_port()}"
    d = tmp_path / "secure"
    assert cli_main(["secure", "init", str(d), "--robots", "r1,r2", "--fleet", "east=e1,e2",
                     "--endpoint", endpoint]) == 0
    yield SimpleNamespace(dir=d, endpoint=endpoint, robot=lambda r: d / f"robot-{r}.json5",
                          controller=d / "controller.json5", router=d / "router.json5",
                          fleet=lambda f: d / f"fleet-{f}.json5")


def _doc(path: Path) -> dict:
    text = path.read_text()
    return json.loads(text[text.index("{"):])


def _open(path: Path, **changes) -> zenoh.Session:
    """Open the session of a config file with some values changed (``None``: removed)."""
    doc = _doc(path)
    for key, value in changes.items():
        node = doc
        *head, last = key.split("/")
        for part in head:
            node = node[part]
        if value is None:
            node.pop(last, None)
        else:
            node[last] = value
    return zenoh.open(zenoh.Config.from_json5(json.dumps(doc)))


class _Heard:
    def __init__(self) -> None:
        self.items: list[tuple[str, bytes]] = []
        self.lock = threading.Lock()

    def __call__(self, sample) -> None:
        with self.lock:
            self.items.append((str(sample.key_expr), sample.payload.to_bytes()))

    def has(self, key: str, payload: bytes) -> bool:
        with self.lock:
            return (key, payload) in self.items


def test_init_writes_every_role_with_secrets_private(bundle):
    d = bundle.dir
    names = {p.name for p in d.iterdir()}
    roles = ("controller", "service", "robot-r1", "robot-r2", "fleet-east")
    assert names == {"ca.pem", "ca-key.pem", "router-cert.pem", "router-key.pem", "users.txt", "router.json5",
                     "controller.json5", "service.json5", "robot-r1.json5", "robot-r2.json5",
                     "fleet-east.json5", "clients"}
    pems = {f"{u}-{k}.pem" for u in roles for k in ("cert", "key")}
    assert {p.name for p in (d / "clients").iterdir()} == pems
    for name in ("ca-key.pem", "router-key.pem", "users.txt", "controller.json5", "service.json5",
                 "robot-r1.json5", "robot-r2.json5", "fleet-east.json5",
                 *(f"clients/{u}-key.pem" for u in roles)):
        assert stat.S_IMODE(os.stat(d / name).st_mode) == 0o600, name
    for name in names:   # every file loads as Zenoh config or is PEM / the users file
        if name.endswith(".json5"):
            zenoh.Config.from_file(str(d / name))
    users = dict(line.split(":", 1) for line in (d / "users.txt").read_text().splitlines())
    assert set(users) == set(roles)
    assert len(set(users.values())) == 5 and all(len(p) >= 24 for p in users.values())
    r1 = _doc(bundle.robot("r1"))
    assert r1["transport"]["auth"]["usrpwd"] == {"user": "robot-r1", "password": users["robot-r1"]}
    assert r1["connect"]["endpoints"] == [bundle.endpoint]
    # mutual TLS: each role's certificate names it (the router's access control matches the name)
    from cryptography import x509

    tls = r1["transport"]["link"]["tls"]
    assert tls["enable_mtls"] is True
    assert _doc(bundle.router)["transport"]["link"]["tls"]["enable_mtls"] is True
    cert = x509.load_pem_x509_certificate(Path(tls["connect_certificate"]).read_bytes())
    assert cert.subject.rfc4514_string() == "CN=robot-r1"
    # again without --force: refused, nothing replaced
    before = (d / "users.txt").read_text()
    assert cli_main(["secure", "init", str(d), "--robots", "r1"]) == 2
    assert (d / "users.txt").read_text() == before
    for bad in (["--fleet", "east"], ["--fleet", "east=r1"], ["--fleet", "a b=x"], []):   # no robots
        robots = ["--robots", "r1"] if bad else []
        assert cli_main(["secure", "init", str(d / "new"), *robots, *bad]) == 2, bad
    assert not (d / "new" / "router.json5").exists()
    # --no-mtls: no client certificates, the router does not ask for one, subjects by user name alone
    plain = d.parent / "plain"
    assert cli_main(["secure", "init", str(plain), "--robots", "r1", "--no-mtls"]) == 0
    assert not (plain / "clients").exists()
    router = _doc(plain / "router.json5")
    assert "enable_mtls" not in router["transport"]["link"]["tls"]
    assert all("cert_common_names" not in sub for sub in router["access_control"]["subjects"])
    assert "connect_certificate" not in _doc(plain / "robot-r1.json5")["transport"]["link"]["tls"]


def test_wrong_password_is_refused_at_connect(bundle):
    with zenoh.open(zenoh.Config.from_file(str(bundle.router))):
        with pytest.raises(Exception, match="(?i)unable to connect"):
            _open(bundle.robot("r1"), **{"transport/auth/usrpwd/password": "not-the-password"})
        with pytest.raises(Exception, match="(?i)unable to connect"):   # no password at all
            _open(bundle.robot("r1"), **{"transport/auth/usrpwd/user": None,
                                         "transport/auth/usrpwd/password": None})
        _open(bundle.robot("r1")).close()   # the right one connects


def test_mutual_tls_a_client_without_a_certificate_of_the_ca_is_refused(bundle, tmp_path):
    no_cert = {"transport/link/tls/enable_mtls": None, "transport/link/tls/connect_certificate": None,
               "transport/link/tls/connect_private_key": None}
    other = tmp_path / "other"   # a second bundle: another CA
    assert cli_main(["secure", "init", str(other), "--robots", "r1", "--endpoint", bundle.endpoint]) == 0
    foreign = {"transport/link/tls/connect_certificate": str(other / "clients/robot-r1-cert.pem"),
               "transport/link/tls/connect_private_key": str(other / "clients/robot-r1-key.pem")}
    with zenoh.open(zenoh.Config.from_file(str(bundle.router))), \
            zenoh.open(zenoh.Config.from_file(str(bundle.controller))) as ctl:
        for changes in (no_cert, foreign):   # right password, no certificate / one the CA never signed
            with pytest.raises(Exception, match="(?i)unable to connect"):
                _open(bundle.robot("r1"), **changes)
        # r2's certificate with r1's password connects (the CA signed it) but matches no subject: denied
        at_ctl = _Heard()
        sub = ctl.declare_subscriber(P.POSE_PREFIX + "/*", at_ctl)
        pose = P.Pose(time.time(), 1.0, 1.0, 0.0, 0.0, 0.0).encode()
        d = bundle.dir / "clients"
        r2_cert = {"transport/link/tls/connect_certificate": str(d / "robot-r2-cert.pem"),
                   "transport/link/tls/connect_private_key": str(d / "robot-r2-key.pem")}
        with _open(bundle.robot("r1"), **r2_cert) as mixed, _open(bundle.robot("r2")) as r2:
            def sent() -> bool:   # positive control: r2 with its own certificate and password gets through
                mixed.put(P.pose_key("r1"), pose)
                r2.put(P.pose_key("r2"), pose)
                return at_ctl.has(P.pose_key("r2"), pose)

            assert wait_for(sent, 10, step=0.1), at_ctl.items
            time.sleep(0.3)
            assert not at_ctl.has(P.pose_key("r1"), pose)
        sub.undeclare()


def test_a_batched_fleet_identity_may_use_its_fleet_keys_and_its_robots_only(bundle):
    with zenoh.open(zenoh.Config.from_file(str(bundle.router))), \
            zenoh.open(zenoh.Config.from_file(str(bundle.controller))) as ctl, \
            zenoh.open(zenoh.Config.from_file(str(bundle.fleet("east")))) as fleet:
        at_ctl, at_fleet = _Heard(), _Heard()
        subs = [ctl.declare_subscriber("lodestar/**", at_ctl),
                # lodestar fleet --batched hears its batch; a fleet of more than 16 robots declares cmd/*
                fleet.declare_subscriber(P.cmds_key("east"), at_fleet),
                fleet.declare_subscriber(P.CMD_SUB, at_fleet),
                fleet.declare_subscriber(P.cmds_key("west"), at_fleet)]
        # its batch for all workers and its per-owner batches (clients.owner_batches), in a group or not
        own = [P.poses_key("east"), P.owner_poses_key("east", "w1"), P.owner_poses_key("east", "w2", "g"),
               P.pose_key("e1"), P.goal_key("e2")]
        foreign = [P.poses_key("west"), P.owner_poses_key("west", "w1"), P.pose_key("r1"), P.goal_key("r2"),
                   P.TRACKS_PREFIX + "/evil"]
        to_fleet = [P.cmds_key("east"), P.cmd_key("e1")]
        not_to_fleet = [P.cmds_key("west"), P.cmd_key("r1")]

        def deliver() -> bool:
            for k in foreign + own:
                fleet.put(k, b"{}")
            for k in not_to_fleet + to_fleet:
                ctl.put(k, b"[]")
            return all(at_ctl.has(k, b"{}") for k in own) and all(at_fleet.has(k, b"[]") for k in to_fleet)

        assert wait_for(deliver, 10, step=0.1), (at_ctl.items, at_fleet.items)
        time.sleep(0.3)
        assert not any(at_ctl.has(k, b"{}") for k in foreign), at_ctl.items
        assert not any(at_fleet.has(k, b"[]") for k in not_to_fleet), at_fleet.items
        for sub in subs:
            sub.undeclare()


def test_a_robot_cannot_command_or_pose_for_another_robot(bundle):
    with zenoh.open(zenoh.Config.from_file(str(bundle.router))) as router, \
            zenoh.open(zenoh.Config.from_file(str(bundle.controller))) as ctl, \
            zenoh.open(zenoh.Config.from_file(str(bundle.robot("r1")))) as r1, \
            zenoh.open(zenoh.Config.from_file(str(bundle.robot("r2")))) as r2:
        at_r2, at_ctl, at_router = _Heard(), _Heard(), _Heard()
        subs = [r2.declare_subscriber(P.cmd_key("r2"), at_r2),
                ctl.declare_subscriber(P.POSE_PREFIX + "/*", at_ctl),
                ctl.declare_subscriber(P.TRACKS_SUB, at_ctl),
                router.declare_subscriber("lodestar/**", at_router)]
        tokens = []
        seen_tokens = _Heard()
        subs.append(ctl.liveliness().declare_subscriber(P.ALIVE_CONTROLLER_PREFIX + "/**", seen_tokens))
        tokens.append(r1.liveliness().declare_token(P.alive_controller_key("fake")))   # a fake controller
        forged_cmd = P.Command(time.time(), -3.0, 0.0, 0.0, 0.0, 1, worker="w1").encode()
        real_cmd = P.Command(time.time(), 0.2, 0.0, 0.0, 0.0, 1, worker="w1").encode()
        forged_pose = P.Pose(time.time(), 9.0, 9.0, 0.0, 0.0, 0.0).encode()
        own_pose = P.Pose(time.time(), 1.0, 1.0, 0.0, 0.0, 0.0).encode()

        def deliver() -> bool:
            r1.put(P.cmd_key("r2"), forged_cmd)
            r1.put(P.pose_key("r2"), forged_pose)
            r1.put(P.TRACKS_PREFIX + "/evil", b"{}")
            r1.put(P.pose_key("r1"), own_pose)
            ctl.put(P.cmd_key("r2"), real_cmd)
            return at_r2.has(P.cmd_key("r2"), real_cmd) and at_ctl.has(P.pose_key("r1"), own_pose)

        # the allowed messages arrive (the subscriptions are in place) ...
        assert wait_for(deliver, 10, step=0.1), (at_r2.items, at_ctl.items)
        time.sleep(0.3)   # ... and the forged ones, sent in the same order before them, never do
        for heard in (at_r2, at_ctl, at_router):
            assert not heard.has(P.cmd_key("r2"), forged_cmd)
            assert not heard.has(P.pose_key("r2"), forged_pose)
            assert not any(k.startswith(P.TRACKS_PREFIX) for k, _ in heard.items)
        assert not any(k.endswith("/fake") for k, _ in seen_tokens.items)
        for ent in subs + tokens:
            ent.undeclare()


def test_the_whole_loop_works_over_tls_with_access_control(bundle):
    """A node behind the secured router (the files as `lodestar serve --zenoh-config` reads them) and a
    simulated robot with its own robot-r1.json5: the goal goes out, commands come back, it arrives."""
    # no --listen/--connect: the node takes the file's mode and TLS listener (zenoh_config.node_config)
    settings = SimpleNamespace(zenoh_listen=[], zenoh_connect=[], zenoh_config=str(bundle.router),
                               default_map="small", rate_hz=20.0)
    node = ControllerNode(settings, None, options=NodeOptions(rate_hz=20.0, node_id="w1"),
                          grids={"small": small_grid()}, registry=CollectorRegistry()).start()
    try:
        with zenoh.open(zenoh.Config.from_file(str(bundle.robot("r1")))) as s:
            assert wait_for(lambda: list(s.liveliness().get(P.ALIVE_CONTROLLER_PREFIX + "/**", timeout=1.0)),
                            20)
            task = FleetTask(SimRobot("r1", 1.0, 1.0, max_speed=0.8), (5.0, 1.0))
            result = run_fleet(s, [task], grid=small_grid(), map_id=None, duration=40.0, rate_hz=40.0,
                               wait_controller_s=10.0)
    finally:
        node.close()
    r = result.robots[0]
    assert result.ok, json.dumps(result.to_json())
    assert r.final_distance < 0.3 and r.commands > 20
    assert r.path_length > 4.0   # around the wall at x = 3 m, not through it
