"""Maps bundled with Lodestar, found through `importlib.resources`.

``warehouse``: a 40 m x 25 m warehouse at 0.1 m per cell (ROS map_server YAML +
PGM): outer walls, six rows of racks with 2.5 m aisles, two cross aisles, a
loading area with pallets and columns. Made by ``make_warehouse.py``
(deterministic; ``python -m service.data.make_warehouse`` rewrites it).

>>> path("warehouse").name
'warehouse.yaml'
>>> "warehouse" in names()
True
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from planning.errors import MapNotFound

__all__ = ["names", "path"]


def _root() -> Path:
    return Path(str(resources.files(__name__)))


def names() -> list[str]:
    """Names of the bundled maps (their YAML files without extension)."""
    return sorted(p.stem for p in _root().glob("*.yaml"))


def path(name: str) -> Path:
    """Path of a bundled file: ``"warehouse"`` gives its YAML, ``"warehouse.pgm"`` that file.

    Raises
    ------
    MapNotFound
        No bundled file of that name.
    """
    p = _root() / (name if "." in name else f"{name}.yaml")
    if "/" in name or "\\" in name or not p.is_file():
        raise MapNotFound(f"no bundled map {name!r} (bundled: {', '.join(names()) or 'none'})")
    return p
