"""Fleet traffic coordination (issue 10): narrow passages of a map and turn-taking in them.

`passage_map` finds the stretches too narrow for two robots from the grid's clearance;
`Coordinator` keeps robots' plans conflict-free there (a reservation table of passages executed in
first-come order, with wait points beside the mouths); `Router` gives a robot facing a wait the fastest
route with the predicted waits (dynamic rerouting). Pure: the simulator and the node both drive it.
"""

from planning.traffic.coordinator import Coordinator, PathChange, TrafficParams
from planning.traffic.passages import Crossing, PassageMap, passage_map
from planning.traffic.routing import Route, Router, route_time

__all__ = ["Coordinator", "Crossing", "PassageMap", "PathChange", "Route", "Router", "TrafficParams",
           "passage_map", "route_time"]
