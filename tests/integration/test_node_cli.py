"""`lodestar controller` as a user runs it: a bad argument is one line and exit 2; settings map to options."""

from __future__ import annotations

import argparse
import subprocess
import sys
from types import SimpleNamespace

import pytest

from service.commands.controller import register
from service.node import ControllerNode, NodeOptions
from service.settings import Settings, from_flags

pytestmark = pytest.mark.timeout(60)


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "service.cli", "controller", *args], capture_output=True,
                          text=True, timeout=50)


@pytest.mark.parametrize(("args", "message"), [
    (["--rate", "0"], "INVALID_REQUEST: --rate must be > 0 Hz"),
    (["--mode", "fancy", "--listen", "tcp/127.0.0.1:1"], "INVALID_REQUEST: controller mode 'fancy'"),
    (["--listen", "tcp/127.0.0.1:1", "--default-map", "/no/such/map.yaml"], "INVALID_MAP"),
])
def test_bad_arguments_give_one_line_and_exit_2(args, message, tmp_path):
    res = run(*args, "--data-dir", str(tmp_path))
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("lodestar controller: ") and message in lines[0]


def test_node_options_follow_the_service_settings(tmp_path):
    o = NodeOptions.from_settings(Settings(data_dir=tmp_path, rate_hz=40.0, default_map="abc"))
    assert o.rate_hz == 40.0 and o.pose_timeout_s == 0.5 and o.kinematics == "holonomic" and o.mode is None
    o = NodeOptions.from_settings(Settings(data_dir=tmp_path, pose_timeout_s=0.3, track_ttl_s=2.0,
                                           kinematics="diff-drive", controller_mode="guided"))
    assert (o.pose_timeout_s, o.track_ttl_s, o.kinematics, o.mode) == (0.3, 2.0, "diff-drive", "guided")


def test_the_safety_layer_switch_reaches_the_controller(tmp_path, monkeypatch):
    assert NodeOptions.from_settings(Settings(data_dir=tmp_path)).safety is True
    monkeypatch.setenv("LODESTAR_SAFETY", "false")
    assert NodeOptions.from_settings(Settings(data_dir=tmp_path)).safety is False
    net = SimpleNamespace(zenoh_connect=[], zenoh_listen=[], zenoh_config=None, rate_hz=20.0,
                          default_map=None)
    assert ControllerNode(net, None, options=NodeOptions(safety=False))._params.safety is False
    assert ControllerNode(net, None)._params.safety is True
    sub = argparse.ArgumentParser().add_subparsers()
    register(sub)
    parser = sub.choices["controller"]
    # the flag, when given, overrides LODESTAR_SAFETY (still "false" here); not given, the variable holds
    assert from_flags(parser.parse_args([]), "controller").safety is False
    assert from_flags(parser.parse_args(["--safety"]), "controller").safety is True
    assert from_flags(parser.parse_args(["--no-safety"]), "controller").safety is False


def test_controller_honours_the_same_variables_as_serve(tmp_path, monkeypatch):
    """One definition: LODESTAR_* reach lodestar controller as they reach lodestar serve; flags win."""
    from service.commands.controller import _settings

    sub = argparse.ArgumentParser().add_subparsers()
    register(sub)
    parser = sub.choices["controller"]
    monkeypatch.setenv("LODESTAR_RATE_HZ", "40")
    monkeypatch.setenv("LODESTAR_MAX_ROBOTS", "7")
    monkeypatch.setenv("LODESTAR_DATA_DIR", str(tmp_path))
    s = _settings(parser.parse_args([]))
    assert (s.rate_hz, s.max_robots, s.data_dir) == (40.0, 7, tmp_path)
    assert s.zenoh_connect == ["tcp/127.0.0.1:7447"]    # nothing said where: join the default router
    o = NodeOptions.from_settings(s)
    assert (o.rate_hz, o.max_robots) == (40.0, 7)
    s = _settings(parser.parse_args(["--rate", "25", "--zenoh-config", "x.json5"]))
    assert s.rate_hz == 25.0 and s.zenoh_connect == [] and s.zenoh_config == "x.json5"
    monkeypatch.setenv("LODESTAR_ZENOH_CONNECT", '["tcp/10.0.0.1:7447"]')
    assert _settings(parser.parse_args([])).zenoh_connect == ["tcp/10.0.0.1:7447"]
    monkeypatch.setenv("LODESTAR_RATE_HZ", "-1")
    res = run("--data-dir", str(tmp_path))
    assert res.returncode == 2 and "LODESTAR_RATE_HZ must be > 0 Hz" in res.stderr, res.stderr
