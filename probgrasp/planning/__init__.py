"""Candidate grasps, expected stability and entropy, and the planners."""

from probgrasp.planning.candidates import GraspSet, candidate_grasps, canonical_grasps
from probgrasp.planning.expected import expected_entropy, expected_stability, predict_grasps
from probgrasp.planning.planners import PLANNERS, Decision, Planner, make_planner

__all__ = ["GraspSet", "candidate_grasps", "canonical_grasps", "expected_entropy", "expected_stability", "predict_grasps",
           "PLANNERS", "Decision", "Planner", "make_planner"]
