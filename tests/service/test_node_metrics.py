"""`service.node_metrics.NodeMetrics`: one set of metrics per registry object."""

from __future__ import annotations

import gc
import weakref

from prometheus_client import CollectorRegistry, generate_latest

from service.node_metrics import NodeMetrics


def test_a_new_registry_never_gets_the_metrics_of_a_collected_one():
    # Regression: metrics were cached by id(registry); once a registry was garbage-collected, a new one
    # could reuse its id, get the old (unregistered) metrics and export an empty text.
    # A registry and its metrics hold each other (a cycle): the young generations' collection frees
    # them (a full gc.collect() costs ~1 s each late in the suite's big heap); the weak reference
    # proves it did, and a full pass runs only if it did not.
    for _ in range(20):
        reg = CollectorRegistry()
        m = NodeMetrics.get(reg)
        assert NodeMetrics.get(reg) is m
        assert b"lodestar_controller_goal_backlog" in generate_latest(reg)
        gone = weakref.ref(reg)
        del reg, m
        gc.collect(1)
        if gone() is not None:
            gc.collect()
        assert gone() is None            # collected: the next registry may reuse its id
