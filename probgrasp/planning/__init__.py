"""Candidate grasps, expected stability and entropy, and the planners."""

from probgrasp.planning.candidates import candidate_grasps, canonical_grasps
from probgrasp.planning.expected import expected_entropy, expected_object_entropy, expected_stability
from probgrasp.planning.lookahead import lookahead_values
from probgrasp.planning.planners import PLANNERS, Decision, Planner, make_planner, parse_method
from probgrasp.pose import GraspSet

__all__ = ["GraspSet", "candidate_grasps", "canonical_grasps", "expected_entropy", "expected_object_entropy", "expected_stability",
           "lookahead_values", "PLANNERS", "Decision", "Planner", "make_planner", "parse_method"]
