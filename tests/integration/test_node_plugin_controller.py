"""The controller node drives robots with a local controller chosen by name (issue 8, docs/plugins.md).

The node runs in the test process with a controller registered there, over real Zenoh sessions on loopback
(free ports, multicast off); every wait is bounded and every session closed.
"""

from __future__ import annotations

import sys
from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from prometheus_client import CollectorRegistry

from clients.zenoh_config import free_port
from planning.control import StepOutput
from planning.control import plugins as plugins_module
from planning.errors import InvalidRequest
from service.node import ControllerNode, NodeOptions
from service.node_state import MAX_REPLANS_PER_TICK

sys.path.insert(0, str(Path(__file__).parent))
from _node_env import GOAL, START, small_grid, wait_for  # noqa: E402
from _node_robot import TestRobot  # noqa: E402

pytestmark = pytest.mark.timeout(60)

#: The plugin's command [m/s] and where it calls the goal reached [m].
EAST, DONE_X = 0.5, 2.0


class East:
    """Drives every robot at +x at `EAST`; "reached" from x >= `DONE_X`. Records what the node gave it."""

    made: list[East] = []

    def __init__(self, params, grid=None, **options):
        self.options, self.grid, self.paths = options, grid, {}
        East.made.append(self)

    def set_robot(self, robot_id, *, radius, max_speed, kinematics="holonomic", group=0, mode=None):
        self.paths.setdefault(robot_id, None)

    def set_path(self, robot_id, waypoints):
        self.paths[robot_id] = np.asarray(waypoints, float)

    def remove_robot(self, robot_id):
        self.paths.pop(robot_id, None)

    def step(self, t, poses, tracks, dt):
        ids = list(poses)
        done = [poses[i][0] >= DONE_X for i in ids]
        cmd = np.array([[0.0, 0.0] if d else [EAST, 0.0] for d in done]).reshape(-1, 2)
        return StepOutput.of(ids, cmd, state=["reached" if d else "navigating" for d in done])


@contextmanager
def running_node(controller: str):
    """A node on a free loopback port using ``controller``; yields (node, endpoint); closed after."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    settings = SimpleNamespace(zenoh_listen=[ep], zenoh_connect=[], zenoh_config=None, default_map="small",
                               rate_hz=20.0)
    options = NodeOptions(rate_hz=20.0, node_id=f"{controller}node", controller=controller)
    node = ControllerNode(settings, None, options=options, grids={"small": small_grid()},
                          registry=CollectorRegistry())
    node.start()
    try:
        yield node, ep
    finally:
        node.close()


@pytest.fixture
def east():
    plugins_module.register_controller("east", East)
    East.made.clear()
    yield
    plugins_module._FACTORIES.pop("east", None)


def test_the_node_drives_robots_with_the_named_controller(east):
    with running_node("east") as (node, ep):
        robot = TestRobot(ep, "r1", START, GOAL).start(20.0)
        assert wait_for(lambda: robot.log.reached(), 20.0), robot.log.states
        robot.stop()
        log = robot.join(5)
    (made,) = East.made  # one controller for the one map, made with the node's replan bound
    assert made.options == {"max_replans": MAX_REPLANS_PER_TICK}
    assert made.grid is not None and made.paths["r1"][0].tolist() == list(START)
    moving = [(c.vx, c.vy) for _, c in log.commands if c.vx or c.vy]
    assert moving and set(moving) == {(EAST, 0.0)}  # every command is the plugin's, none the APF's
    assert "reached" in log.states and "failed" not in log.states


def test_a_failing_plugin_costs_its_ticks_and_the_node_goes_on(east, caplog):
    class Broken(East):
        def step(self, t, poses, tracks, dt):
            raise ZeroDivisionError("plugin bug")

    plugins_module.register_controller("broken", Broken)
    try:
        with running_node("broken") as (node, ep):
            robot = TestRobot(ep, "r1", START, GOAL).start(20.0, until_reached=False)
            assert wait_for(lambda: node.stats.tick_errors >= 3, 20.0)
            ticks = node.stats.ticks
            assert wait_for(lambda: node.stats.ticks >= ticks + 5, 5.0)  # the loop goes on
            assert node.robot_states().get("r1") != "reached"
            # counted and logged as this map's step failure (the other maps' steps of the tick still run)
            assert any("controller step on map small: Broken.step failed: ZeroDivisionError: plugin bug"
                       in r.getMessage() for r in caplog.records)
            robot.stop()
            robot.join(5)
    finally:
        plugins_module._FACTORIES.pop("broken", None)


def test_an_unknown_controller_is_refused_naming_the_known_ones():
    with pytest.raises(InvalidRequest, match=r"^unknown controller 'dwb' \(known: improved-apf"):
        NodeOptions(controller="dwb")
