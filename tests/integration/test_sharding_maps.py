"""Maps reach workers over Zenoh: the service's store answers ``lodestar/map/{id}``, workers cache by id.

A "service" (a router session in this process with a `MapServer` on a real SQLite `MapStore`) and a worker
node without any store on a free loopback port; a test robot sends a goal naming the stored map's id. The
service then goes away (its queryable undeclared, the store closed): the worker still serves a new goal on
the same map from its cache. The service then comes back on the same SQLite file: the map is intact and
answered over Zenoh again. Bounded, event-driven waits.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
import zenoh
from prometheus_client import CollectorRegistry

from clients.zenoh_config import free_port, make_config
from planning.errors import MapNotFound
from service.map_share import MapServer, fetch_map, map_key
from service.node import ControllerNode, NodeOptions
from service.store import MapStore

sys.path.insert(0, str(Path(__file__).parent))
from _node_env import GOAL, START, small_grid, wait_for  # noqa: E402
from _node_robot import TestRobot  # noqa: E402

pytestmark = pytest.mark.timeout(120)


def test_worker_plans_on_a_map_it_fetched_and_keeps_it_while_the_service_is_gone(tmp_path):
    ep = f"tcp/127.0.0.1:{free_port()}"
    store = MapStore(tmp_path / "maps.sqlite3")
    map_id = store.put(small_grid())[0].map_id
    settings = SimpleNamespace(zenoh_listen=[], zenoh_connect=[ep], zenoh_config=None, default_map=None,
                               rate_hz=20.0)
    with zenoh.open(make_config("router", listen=[ep])) as router:
        server = MapServer(router, store)
        node = ControllerNode(settings, None, options=NodeOptions(node_id="remote"),
                              registry=CollectorRegistry()).start()
        try:
            with pytest.raises(MapNotFound, match="no one answered"):
                fetch_map(router, "0" * 24, timeout=1.0)
            robot = TestRobot(ep, "m1", START, GOAL, map_id=map_id).start(60)
            assert wait_for(lambda: robot.log.paths and "navigating" in robot.log.states, 30), robot.log
            robot.stop()
            robot.join(5)
            assert node._fetched.fetched == 1 and server.answered >= 1
            t = time.monotonic()
            server.close()
            store.close()
            assert time.monotonic() - t < 2.0  # the server's thread ends with its queryable
            # the service is gone; the worker serves a new goal on the same map from its cache
            back = TestRobot(ep, "m2", GOAL, START, map_id=map_id).start(60)
            assert wait_for(lambda: back.log.paths and "navigating" in back.log.states, 30), back.log.states
            back.stop()
            back.join(5)
            assert back.log.paths[0].map_id == map_id
            assert node._fetched.fetched == 1
            # the service comes back on the same file: the stored map is intact and answered again
            store = MapStore(tmp_path / "maps.sqlite3")
            server = MapServer(router, store)
            again = fetch_map(router, map_id, timeout=5.0)
            assert (again.occupied == small_grid().occupied).all()
            assert again.resolution == small_grid().resolution
        finally:
            node.close()
            server.close()
            store.close()
    assert map_key(map_id).endswith(map_id)
