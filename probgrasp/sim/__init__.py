"""The worlds grasps are executed in: the PyBullet ``GraspWorld`` (the only part of probgrasp that
imports pybullet, loaded when first asked for: PyBullet is optional on Pythons it has no wheels
for), the ``ReplayWorld`` of recorded attempts, and the ``World`` protocol both follow."""

from typing import TYPE_CHECKING

from probgrasp.sim.attempts import AttemptLog, read_attempts
from probgrasp.sim.objects import OBJECTS, ObjectSpec, get_object, register_object
from probgrasp.sim.protocol import World
from probgrasp.sim.replay import ReplayMismatch, ReplayWorld
from probgrasp.sim.result import GraspResult
from probgrasp.sim.worlds import open_world, parse_world

if TYPE_CHECKING:  # for readers and the API reference; at run time ``__getattr__`` imports it when asked for
    from probgrasp.sim.world import GraspWorld

__all__ = ["AttemptLog", "GraspResult", "GraspWorld", "OBJECTS", "ObjectSpec", "ReplayMismatch", "ReplayWorld", "World", "get_object",
           "open_world", "parse_world", "read_attempts", "register_object"]


def __getattr__(name: str):
    if name == "GraspWorld":  # imports pybullet (``ModuleNotFoundError`` saying what to do without it)
        from probgrasp.sim.world import GraspWorld

        return GraspWorld
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
