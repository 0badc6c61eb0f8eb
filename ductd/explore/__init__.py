"""Exploration: where the robot goes next (Map Edge, a frontier baseline), and the duct graph.

``mapedge.MapEdgeExplorer`` is the paper's method (perimeter openings of a window around
the robot, a stack of branching points explored depth first) with cycle handling;
``frontier.FrontierExplorer`` is the nearest-frontier baseline; both follow
``types.Explorer``. ``topology.Topology`` records junctions, dead ends and hazards as a
graph; ``harness`` runs either explorer offline against a world with perfect motion.
"""

from .types import Complete, Decision, Explorer, Goal, TrinaryWindow

__all__ = ["Complete", "Decision", "Explorer", "Goal", "TrinaryWindow"]
