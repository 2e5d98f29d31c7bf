"""A world that serves recorded attempts (``probgrasp.sim.attempts``) instead of simulating them:
a belief, a planner's choices and a calibration can be evaluated offline on grasps that were
really made, by a real hand or an earlier simulation.

Matching: the k-th ``execute`` is answered with the file's k-th attempt, and only if it asks for
the grasp that was recorded (same approach, position within ``position_tolerance`` metres,
``psi`` and spread within ``angle_tolerance`` radians) on the object where it was recorded
(when its pose was recorded). A planner that chooses another grasp than the one made cannot be
replayed: its readings were never sensed, and the world says so (``ReplayMismatch``).
"""

from __future__ import annotations

import copy
import math

from probgrasp.pose import Grasp, Pose2D, as_pose2d, wrap_angle
from probgrasp.sim.attempts import RecordedAttempt, read_attempts
from probgrasp.sim.result import GraspResult


class ReplayMismatch(ValueError):
    """A replay was asked for an attempt its recording does not hold (another grasp, another
    object pose, more attempts than were made)."""


class ReplayWorld:
    """The attempts recorded in ``path``, served in order (a ``probgrasp.sim.protocol.World``).

    >>> world = ReplayWorld("logs/demo/attempts.jsonl")  # doctest: +SKIP
    >>> run_episode(prior, world.object_name, "stability", world=world, true_pose=world.recorded_pose)  # doctest: +SKIP

    ``object``, if given, must be the recording's. Reading the file checks every line; a bad
    one raises at once, naming it.
    """

    def __init__(self, path, object: str | None = None, position_tolerance: float = 1e-6, angle_tolerance: float = 1e-6):
        for name, value in (("position_tolerance", position_tolerance), ("angle_tolerance", angle_tolerance)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        self.path = path
        self.attempts: list[RecordedAttempt] = read_attempts(path)
        recorded = self.attempts[0].result.object
        if object is not None and object != recorded:
            raise ValueError(f"{path} records attempts on the {recorded!r}, not the {object!r}")
        self.position_tolerance, self.angle_tolerance = float(position_tolerance), float(angle_tolerance)
        self.num_served = 0
        self._open = True

    @property
    def object_name(self) -> str:
        return self.attempts[0].result.object

    @property
    def recorded_pose(self) -> list[float] | None:
        """The object's true pose ``[x, y, theta]`` at the first attempt, if it was recorded (pass
        it as an episode's ``true_pose``)."""
        first = self.attempts[0]
        return list(first.result.object_pose) if first.pose_known else None

    # -- lifetime ----------------------------------------------------------------------------
    def close(self) -> None:
        self._open = False

    def __enter__(self) -> "ReplayWorld":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- the attempts ------------------------------------------------------------------------
    def check_object_pose(self, object_pose) -> tuple[float, float, float]:
        """``(x, y, theta)`` of one pose, if it is where the next attempt found the object (within
        the tolerances) or that attempt's pose was not recorded; ``ReplayMismatch`` otherwise."""
        x, y, theta = as_pose2d(object_pose, "object_pose").tolist()
        if self.num_served < len(self.attempts):
            attempt = self.attempts[self.num_served]
            if attempt.pose_known:
                rx, ry, rtheta = attempt.result.object_pose
                if (max(abs(x - rx), abs(y - ry)) > self.position_tolerance
                        or abs(float(wrap_angle(theta - rtheta))) > self.angle_tolerance):
                    raise ReplayMismatch(f"attempt {self.num_served + 1} of {self.path} was made with the object at "
                                         f"({rx:.4f}, {ry:.4f}, {rtheta:.4f}), not at ({x:.4f}, {y:.4f}, {theta:.4f}): "
                                         f"pass the recording's pose as the episode's true pose (ReplayWorld.recorded_pose)")
        return x, y, theta

    def execute(self, grasp: Grasp, object_pose: Pose2D, trace_every: int = 0, allow_miss: bool = False) -> GraspResult:
        """The next recorded attempt, if it made ``grasp`` on the object at ``object_pose``.

        ``trace_every`` is checked and otherwise ignored (a recording keeps no frames of the
        motion); ``allow_miss`` is ignored (the attempt was made, miss or not). A copy of the
        recorded result is returned; an unrecorded ``object_pose`` is filled from the argument.
        Raises ``ReplayMismatch`` for another grasp or pose, or once every attempt was served.
        """
        if not self._open:
            raise RuntimeError(f"this ReplayWorld of {self.path} is closed; create a new one to replay its attempts again")
        if not isinstance(grasp, Grasp):
            raise TypeError(f"grasp must be a probgrasp.Grasp, got {type(grasp).__name__}: {grasp!r}")
        if isinstance(trace_every, bool) or not isinstance(trace_every, int) or trace_every < 0:
            raise ValueError(f"trace_every must be an int >= 0, got {trace_every!r}")
        pose = self.check_object_pose(object_pose)
        if self.num_served >= len(self.attempts):
            raise ReplayMismatch(f"{self.path} holds {len(self.attempts)} attempts, all served: an episode that goes on longer "
                                 f"than the recorded one cannot be replayed")
        attempt = self.attempts[self.num_served]
        recorded = Grasp.from_dict(attempt.result.grasp)
        if not self._same_grasp(grasp, recorded):
            raise ReplayMismatch(f"attempt {self.num_served + 1} of {self.path} made the grasp {recorded}, not {grasp}: a planner "
                                 f"that chooses another grasp than the one made cannot be replayed (tolerances "
                                 f"{self.position_tolerance:g} m, {self.angle_tolerance:g} rad)")
        result = copy.deepcopy(attempt.result)
        if not attempt.pose_known:
            result.object_pose = list(pose)
        self.num_served += 1
        return result

    def _same_grasp(self, grasp: Grasp, recorded: Grasp) -> bool:
        return (grasp.approach == recorded.approach
                and max(abs(grasp.x - recorded.x), abs(grasp.y - recorded.y)) <= self.position_tolerance
                and max(abs(float(wrap_angle(grasp.psi - recorded.psi))), abs(grasp.spread - recorded.spread)) <= self.angle_tolerance)
