"""What a world is: the ``World`` protocol that episodes, studies and calibration need of the
thing grasps are executed in (the PyBullet ``GraspWorld``, the ``ReplayWorld`` of recorded
attempts, a real hand behind the same four methods).

Frames and units are the package's: poses are planar ``(x, y, theta)`` in the table's world
frame (metres, radians wrapped to ``(-pi, pi]``), grasps are ``probgrasp.Grasp`` in that frame.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from probgrasp.pose import Grasp, Pose2D
from probgrasp.sim.result import GraspResult


@runtime_checkable
class World(Protocol):
    """One object on one table, and a hand that grasps it.

    A world is used by one thread, for a sequence of attempts, then closed; ``with world:``
    closes it on leaving the block. Every method checks its arguments first and raises before
    it moves anything (a refused call changes nothing: the next attempt is the same as it
    would have been).
    """

    @property
    def object_name(self) -> str:
        """The name of the object in this world (``probgrasp.sim.objects``: ``"box"``, a user's
        object); its learned models are the ones whose readings this world must produce."""
        ...

    def check_object_pose(self, object_pose: Pose2D) -> tuple[float, float, float]:
        """``(x, y, theta)`` floats (metres, radians) of one pose given as a ``Pose2D``, a
        sequence of three numbers or a ``(3,)`` tensor, if this world can place (or has placed)
        its object there. ``TypeError`` for a non-number, ``ValueError`` for a batch, NaN,
        infinity, or a pose this world cannot serve (off its table, not the recorded one)."""
        ...

    def execute(self, grasp: Grasp, object_pose: Pose2D, trace_every: int = 0, allow_miss: bool = False) -> GraspResult:
        """Make one grasp attempt on the object at ``object_pose`` and return what it produced.

        The readings the models use must be present and in range: ``joint_angles`` six finite
        flexion angles in radians, in ``(-pi, pi]`` (``hand.FLEX_JOINTS`` order; as measured: a
        finger pushed back by the object may read beyond its joint's limits, and does in PyBullet),
        ``pad_contacts`` seven booleans (``hand.PAD_LINKS``), ``approach_depth`` metres from the
        pre-grasp point ``PREGRASP_DISTANCE`` behind the grasp point (at most that distance),
        ``approach_stop`` one of ``APPROACH_STOPS`` and ``stable`` the shake test's outcome;
        ``object_pose_after`` is where the attempt left the object (world frame).

        ``trace_every > 0`` asks for frames of the motion in ``result.trajectory`` where the
        world has them (a recording has none). A grasp that cannot reach the object at
        ``object_pose`` may be refused with ``ValueError`` unless ``allow_miss`` (an episode,
        whose planner does not know the pose, passes it: a miss is evidence). ``TypeError`` for
        a ``grasp`` that is not a ``Grasp``; ``ValueError`` for a bad pose or ``trace_every``;
        ``RuntimeError`` once closed.
        """
        ...

    def close(self) -> None:
        """Release what the world holds (a simulator client, a file, a connection). Closing
        twice is harmless; ``execute`` on a closed world raises ``RuntimeError``."""
        ...

    def __enter__(self) -> "World":
        ...

    def __exit__(self, *exc) -> None:
        ...
