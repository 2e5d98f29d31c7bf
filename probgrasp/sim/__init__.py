"""The PyBullet grasp world (the only part of probgrasp that imports pybullet)."""

from probgrasp.sim import bullet as _bullet  # noqa: F401  (first: imports pybullet without its banner)
from probgrasp.sim.objects import OBJECTS, ObjectSpec, get_object, register_object
from probgrasp.sim.world import GraspResult, GraspWorld

__all__ = ["GraspResult", "GraspWorld", "OBJECTS", "ObjectSpec", "get_object", "register_object"]
