"""The PyBullet grasp world (the only part of probgrasp that imports pybullet)."""

from probgrasp.sim.objects import OBJECTS, ObjectSpec, get_object
from probgrasp.sim.world import GraspResult, GraspWorld

__all__ = ["GraspResult", "GraspWorld", "OBJECTS", "ObjectSpec", "get_object"]
