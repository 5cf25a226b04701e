"""Fleet traffic coordination (issue 10): narrow passages of a map and turn-taking in them.

`passage_map` finds the stretches too narrow for two robots from the grid's clearance;
`Coordinator` keeps robots' plans conflict-free there (a reservation table of passages executed in
first-come order, with wait points beside the mouths). Pure: the simulator and the node both drive it.
"""

from planning.traffic.coordinator import Coordinator, PathChange, TrafficParams
from planning.traffic.passages import Crossing, PassageMap, passage_map

__all__ = ["Coordinator", "Crossing", "PassageMap", "PathChange", "TrafficParams", "passage_map"]
