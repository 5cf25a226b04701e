"""One router per resource: maps, plan (plan + prune), paths, health (healthz + metrics)."""
