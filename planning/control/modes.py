"""The controller modes: what each switches on (`ModeSpec`) and the name -> spec registry.

A mode is a set of switches the one control law (`planning.control.pipeline.step`) reads per robot, so a
single step can serve robots in different modes. Lodestar's four modes (`planning.vocabulary.Mode`) are
registered here, in order of sophistication (the paper's Table 3 columns, then the predictive extension).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planning.vocabulary import Mode

__all__ = ["MODES", "MODE_REGISTRY", "ModeSpec", "mode_flags"]


@dataclass(frozen=True)
class ModeSpec:
    """What a controller mode switches on.

    Attributes
    ----------
    anchors : bool      follow the pruned A* waypoints as successive anchors (else the goal only)
    elliptic : bool     elliptic range of eq. 5-7 and the perpendicular escape of section 5.4
                        (else the fixed rho0 = b of the classic method)
    predictive : bool   time-to-collision evasion with a committed side, and replanning when stuck
    summary : str
    """

    anchors: bool
    elliptic: bool
    predictive: bool
    summary: str


#: The mode registry: name -> what it switches on, in order of sophistication.
MODE_REGISTRY: dict[str, ModeSpec] = {
    Mode.APF: ModeSpec(False, False, False, "classic APF: attraction to the final goal only, fixed rho0"),
    Mode.GUIDED: ModeSpec(True, False, False, "A* anchors + classic fixed rho0"),
    Mode.ELLIPTIC: ModeSpec(True, True, False,
                              "A* anchors + elliptic rho0 + perpendicular escape (the paper)"),
    Mode.PREDICTIVE: ModeSpec(True, True, True,
                                "elliptic + time-to-collision evasion + replanning when stuck"),
}
#: Controller mode names, in registry order.
MODES: tuple[str, ...] = tuple(MODE_REGISTRY)


def mode_flags() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-mode switches as bool arrays indexed by mode code (the index into `MODES`).

    Returns
    -------
    anchors, elliptic, predictive : ndarray (len(MODES),) of bool
    """
    return _FLAGS


_FLAGS = (np.array([m.anchors for m in MODE_REGISTRY.values()]),
          np.array([m.elliptic for m in MODE_REGISTRY.values()]),
          np.array([m.predictive for m in MODE_REGISTRY.values()]))
