"""Candidate grasps, expected stability and entropy, and the planners."""

from probgrasp.planning.candidates import GraspSet, candidate_grasps, canonical_grasps
from probgrasp.planning.expected import expected_entropy, expected_object_entropy, expected_stability, predict_grasps
from probgrasp.planning.lookahead import lookahead_values
from probgrasp.planning.planners import PLANNERS, Decision, Planner, make_planner, parse_method

__all__ = ["GraspSet", "candidate_grasps", "canonical_grasps", "expected_entropy", "expected_object_entropy", "expected_stability", "predict_grasps",
           "lookahead_values", "PLANNERS", "Decision", "Planner", "make_planner",
           "parse_method"]
