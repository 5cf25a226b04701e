"""Controller plugins (issue 8): the `LocalController` seam, the registry, entry points, registered modes.

The plugin of docs/plugins.md is installed as a distribution would be (its module and a ``*.dist-info`` with
``entry_points.txt`` on the path of a subprocess) and run through the simulator and `lodestar scenario run`.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from planning.control import (
    MODES,
    Controller,
    ControllerParams,
    LocalController,
    ModeSpec,
    StepOutput,
    Tracks,
    controller_names,
    make_controller,
    register_controller,
    register_mode,
)
from planning.control import modes as modes_module
from planning.control import plugins as plugins_module
from planning.errors import InvalidRequest
from planning.scenario import load_scenario
from planning.simulate import run_scenario

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs" / "plugins.md"
LODESTAR = str(Path(sys.executable).with_name("lodestar"))
SUBPROCESS_TIMEOUT = 120


def _example(name: str) -> str:
    """The fenced block after ``<!-- example: NAME -->`` in docs/plugins.md."""
    m = re.search(rf"<!-- example: {re.escape(name)} -->\n```\w*\n(.*?)```", DOCS.read_text(), re.S)
    assert m, f"docs/plugins.md has no example {name}"
    return m.group(1)


#: The docs' scenario: a wall from the floor to y = 4 m between start and goal; the path goes over it.
WALL = json.loads(_example("over-the-wall.json"))


@pytest.fixture
def installed(tmp_path):
    """The docs' plugin as ``pip install`` lays it out: the module and its dist-info, in a site directory."""
    site = tmp_path / "site"
    info = site / "lodestar_pursuit-0.1.dist-info"
    info.mkdir(parents=True)
    (site / "lodestar_pursuit.py").write_text(_example("lodestar_pursuit.py"))
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: lodestar-pursuit\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(_example("entry_points.txt"))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), str(ROOT)])}
    return site, env


def _run(cmd: list[str], env: dict, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, text=True, timeout=SUBPROCESS_TIMEOUT)


# -- through an installed distribution -------------------------------------------------------------


def test_the_docs_plugin_runs_through_the_simulator(installed, tmp_path):
    site, env = installed
    f = tmp_path / "over-the-wall.json"
    f.write_text(json.dumps(WALL))
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**WALL, "controller": {"plugin": "dwb"}}))
    code = f"""
import contextlib, io, json
from planning.control import LocalController, ControllerParams, MODES, controller_names, make_controller
from planning.scenario import load_scenario
from planning.simulate import run_scenario
from service.cli import main

sc = load_scenario({str(f)!r})
res = run_scenario(sc)
c = make_controller("pursuit", ControllerParams())
cli = {{}}
for name, argv in (("mode", ["scenario", "run", {str(f)!r}, "--json", "--controller", "improved-apf",
                             "--mode", "anchored-evasion"]),
                   ("unknown", ["scenario", "run", {str(bad)!r}])):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    cli[name] = {{"rc": rc, "out": out.getvalue(), "err": err.getvalue()}}
print(json.dumps({{"result": res.to_json(), "final": res.final_state, "controller": res.controller,
                  "names": controller_names(), "protocol": isinstance(c, LocalController),
                  "type": type(c).__name__, "mode_known": "anchored-evasion" in MODES,
                  "paths": [p.tolist() for p in res.log.paths], "cli": cli}}))
"""
    p = _run([sys.executable, "-c", code], env, tmp_path)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert out["controller"] == "pursuit" and out["result"]["controller"] == "pursuit"
    assert out["names"][:2] == ["improved-apf", "pursuit"]
    assert out["protocol"] and out["type"] == "Pursuit" and out["mode_known"]
    assert out["final"] == ["reached", "reached"]
    for r in out["result"]["robots"]:
        assert r["reached"] and not r["collided"], r
        assert r["safety_steps"] == 0  # the plugin has no safety layer: this was not Lodestar's controller
        assert 0.95 < r["path_ratio"] < 1.02  # pure pursuit of the planned waypoints
    assert len(out["paths"][0]) >= 3  # the path over the wall has corners

    # the plugin's mode, chosen on the command line for Lodestar's own controller (its safety layer acts)
    mode = out["cli"]["mode"]
    assert mode["rc"] == 0, mode["err"]
    j = json.loads(mode["out"])
    assert j["mode"] == "anchored-evasion" and "controller" not in j
    assert all(r["reached"] and not r["collided"] for r in j["robots"])
    assert sum(r["safety_steps"] for r in j["robots"]) > 0

    # an unknown name in the file: one line naming it and the known ones, exit 2
    unknown = out["cli"]["unknown"]
    assert unknown["rc"] == 2 and unknown["err"].strip().splitlines() == [
        "lodestar scenario: INVALID_REQUEST: controller.plugin: unknown controller 'dwb' "
        "(known: improved-apf, pursuit)"]


def test_the_docs_plugin_runs_through_lodestar_scenario_run(installed, tmp_path):
    site, env = installed
    f = tmp_path / "over-the-wall.json"
    f.write_text(json.dumps(WALL))
    p = _run([LODESTAR, "scenario", "run", str(f), "--json"], env, tmp_path)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert out["controller"] == "pursuit" and all(r["reached"] for r in out["robots"])
    assert all(r["safety_steps"] == 0 for r in out["robots"])


# -- in process: the registry and its errors ---------------------------------------------------------


@pytest.fixture
def registry():
    """Names registered by a test are removed afterwards."""
    before_c, before_m = dict(plugins_module._FACTORIES), dict(modes_module.MODE_REGISTRY)
    yield
    plugins_module._FACTORIES.clear()
    plugins_module._FACTORIES.update(before_c)
    modes_module.MODE_REGISTRY.clear()
    modes_module.MODE_REGISTRY.update(before_m)
    modes_module._reset_flags()


class _Straight:
    """Drives every robot at +x at 0.1 m/s; 'navigating' until x >= 3 m."""

    def __init__(self, params, grid=None, **options):
        self.options = options
        self.ids: set[str] = set()

    def set_robot(self, robot_id, *, radius, max_speed, kinematics="holonomic", group=0, mode=None):
        self.ids.add(robot_id)

    def set_path(self, robot_id, waypoints):
        pass

    def remove_robot(self, robot_id):
        self.ids.discard(robot_id)

    def step(self, t, poses, tracks, dt):
        ids = list(poses)
        state = ["reached" if poses[i][0] >= 3.0 else "navigating" for i in ids]
        return StepOutput.of(ids, np.tile([0.1, 0.0], (len(ids), 1)), state=state)


def test_builtin_controller_is_the_default_and_satisfies_the_protocol():
    c = make_controller(None, ControllerParams(), max_replans=3)
    assert type(c) is Controller and isinstance(c, LocalController) and c.max_replans == 3
    assert controller_names()[0] == "improved-apf"


def test_unknown_controller_names_it_and_the_known_ones(registry):
    register_controller("straight", _Straight)
    with pytest.raises(InvalidRequest, match=r"^unknown controller 'mpc' \(known: improved-apf, straight\)$"):
        make_controller("mpc", ControllerParams())


def test_a_registered_controller_drives_the_simulator(registry):
    register_controller("straight", _Straight)
    sc = load_scenario({"name": "line", "map": {"width": 5, "height": 2, "resolution": 0.5}, "dt": 0.1,
                        "duration": 60, "robots": [{"id": "r1", "start": [0.5, 1], "goal": [3.0, 1]}]})
    res = run_scenario(sc, controller="straight")
    assert res.controller == "straight" and res.final_state == ["reached"]
    # within the 0.1 m goal tolerance after 2.4 m at 0.1 m/s
    assert res.robots[0].reached and res.robots[0].time_to_goal == pytest.approx(24.0, abs=0.15)
    assert run_scenario(sc).controller == "improved-apf"  # the file's (default) controller otherwise


def test_a_plugin_state_outside_the_vocabulary_is_refused(registry):
    class Odd(_Straight):
        def step(self, t, poses, tracks, dt):
            return StepOutput.of(list(poses), np.zeros((len(poses), 2)), state=["dancing"] * len(poses))

    register_controller("odd", Odd)
    sc = load_scenario({"name": "line", "map": {"width": 5, "height": 2, "resolution": 0.5}, "dt": 0.1,
                        "duration": 1, "robots": [{"id": "r1", "start": [0.5, 1], "goal": [3.0, 1]}]})
    with pytest.raises(InvalidRequest, match="controller 'odd' reported the state 'dancing'"):
        run_scenario(sc, controller="odd")


def test_factory_failures_name_the_controller(registry):
    register_controller("empty", lambda params, grid=None, **kw: object())
    with pytest.raises(InvalidRequest, match="controller 'empty': .* no set_robot, set_path, remove_robot, "
                                             "step method"):
        make_controller("empty", ControllerParams())

    def broken(params, grid=None):
        raise RuntimeError("no licence")

    register_controller("broken", broken)
    with pytest.raises(InvalidRequest, match="^controller 'broken': its factory failed: RuntimeError: no "
                                             "licence$"):
        make_controller("broken", ControllerParams())
    with pytest.raises(ValueError, match="already registered"):
        register_controller("broken", broken)
    with pytest.raises(ValueError, match="callable"):
        register_controller("x", "not a factory")


def test_a_registered_mode_is_one_call_and_drives_the_step(registry):
    # a copy of "predictive" under a new name must command exactly what "predictive" commands
    spec = dataclasses.replace(modes_module.MODE_REGISTRY["predictive"], summary="copy")
    register_mode("predictive-copy", spec)
    assert "predictive-copy" in MODES and ControllerParams(mode="predictive-copy").mode == "predictive-copy"
    cmds, threats = {}, {}
    for mode in ("predictive", "predictive-copy", "guided"):  # head-on: the evasion commits to a side
        c = Controller(ControllerParams(mode=mode))
        c.set_robot("r1", radius=0.2, max_speed=0.5)
        c.set_path("r1", np.array([[0.0, 0.0], [30.0, 0.0]]))
        cmds[mode], threats[mode] = [], []
        for k in range(40):
            tr = Tracks(np.array([[12.0 - 0.1 * k, 0.0]]), np.array([[-1.0, 0.0]]), 0.2, ["o1"])
            out = c.step(0.1 * k, {"r1": np.array([0.03 * k, 0.0, 0.0, 0.3, 0.0])}, tr, 0.1)
            cmds[mode].append(out.cmd_xy[0])
            threats[mode].append(bool(out.threat[0]))
    assert np.array_equal(cmds["predictive"], cmds["predictive-copy"])
    assert any(threats["predictive-copy"]) and not any(threats["guided"])
    with pytest.raises(ValueError, match="already registered"):
        register_mode("guided", ModeSpec(True, False, False))
    with pytest.raises(InvalidRequest, match="controller mode 'warp' is not one of apf, guided, elliptic, "
                                             "predictive, predictive-copy"):
        ControllerParams(mode="warp")
