"""The worlds grasps are executed in: the PyBullet ``GraspWorld`` (the only part of probgrasp that
imports pybullet), the ``ReplayWorld`` of recorded attempts, and the ``World`` protocol both follow."""

from probgrasp.sim import bullet as _bullet  # noqa: F401  (first: imports pybullet without its banner)
from probgrasp.sim.attempts import AttemptLog, read_attempts
from probgrasp.sim.objects import OBJECTS, ObjectSpec, get_object, register_object
from probgrasp.sim.protocol import World
from probgrasp.sim.replay import ReplayMismatch, ReplayWorld
from probgrasp.sim.world import GraspResult, GraspWorld
from probgrasp.sim.worlds import open_world, parse_world

__all__ = ["AttemptLog", "GraspResult", "GraspWorld", "OBJECTS", "ObjectSpec", "ReplayMismatch", "ReplayWorld", "World", "get_object",
           "open_world", "parse_world", "read_attempts", "register_object"]
