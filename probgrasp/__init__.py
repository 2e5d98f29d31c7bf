"""probgrasp: sensor-based grasp planning under object-pose uncertainty.

Public names: ``Pose2D`` and ``Grasp`` (``probgrasp.pose``), ``run_episode``
(``probgrasp.episode``); the simulator is ``probgrasp.sim.GraspWorld``.
"""

from probgrasp.episode import run_episode
from probgrasp.pose import Grasp, Pose2D, relative_pose, wrap_angle

__all__ = ["Grasp", "Pose2D", "relative_pose", "run_episode", "wrap_angle"]
__version__ = "0.1.0"
