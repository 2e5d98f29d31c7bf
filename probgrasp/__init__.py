"""probgrasp: sensor-based grasp planning under object-pose uncertainty.

The front door (everything a script needs, from one import)::

    from probgrasp import (BeliefConfig, Grasp, GraspWorld, ParticleBelief, Pose2D, load_models,
                           make_planner, priors, run_episode)

``Pose2D`` and ``Grasp`` are batched planar poses and grasps; ``priors`` builds pose priors
(any callable with ``pyro.sample`` sites ``x``, ``y``, ``theta`` is one too); ``load_models``
reads an object's learned models; ``ParticleBelief`` (with ``BeliefConfig``) is the belief
over the object's pose; ``make_planner`` turns a method spec into a planner; ``GraspWorld`` is
the PyBullet simulator (imported when first used: PyBullet is optional where it has no wheels);
``run_episode`` runs plan, execute and update until a grasp holds.
"""

from typing import TYPE_CHECKING

from probgrasp import priors
from probgrasp.belief import BeliefConfig, ParticleBelief
from probgrasp.episode import run_episode
from probgrasp.gp.checkpoint import load_models
from probgrasp.planning.planners import make_planner
from probgrasp.pose import Grasp, Pose2D, relative_pose, wrap_angle
from probgrasp.sim import GraspResult

if TYPE_CHECKING:  # for readers and the API reference; at run time ``__getattr__`` imports it when asked for
    from probgrasp.sim.world import GraspWorld

__all__ = ["BeliefConfig", "Grasp", "GraspResult", "GraspWorld", "ParticleBelief", "Pose2D", "load_models", "make_planner", "priors",
           "relative_pose", "run_episode", "wrap_angle"]
__version__ = "0.1.0"


def __getattr__(name: str):
    if name == "GraspWorld":
        from probgrasp.sim.world import GraspWorld

        return GraspWorld
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
