"""What every world must do (``probgrasp.sim.protocol.World``), as checks any world's tests can
call: a ``WorldCase`` says how to make a fresh world and which attempts a fresh one serves, and
each ``check_*`` function raises ``AssertionError`` where the world falls short.

A new world (a real hand's driver, another simulator) passes when ``tests/test_worlds.py``'s
parametrized tests pass on a case of it. Keep a case to a handful of attempts: every check
makes them again on a fresh world.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import pytest
import torch

from probgrasp.gp.prediction import Readings
from probgrasp.pose import Grasp, Pose2D
from probgrasp.sim import hand
from probgrasp.sim.protocol import World
from probgrasp.sim.result import APPROACH_STOPS, PREGRASP_DISTANCE, GraspResult



@dataclass
class WorldCase:
    """``make()``: a fresh world of ``object`` (the same seed every call); ``attempts``: the
    ``(grasp, (x, y, theta))`` pairs a fresh world serves, in that order."""

    name: str
    object: str
    make: Callable[[], World]
    attempts: list[tuple[Grasp, tuple[float, float, float]]]


def run(world: World, attempts) -> list[GraspResult]:
    return [world.execute(grasp, Pose2D(*pose), allow_miss=True) for grasp, pose in attempts]


def without_trajectory(result: GraspResult) -> dict:
    return {k: v for k, v in result.to_dict().items() if k != "trajectory"}


def check_is_a_world(case: WorldCase) -> None:
    with case.make() as world:
        assert isinstance(world, World)
        assert world.object_name == case.object


def check_results_hold_the_readings_in_range(case: WorldCase) -> None:
    """Every attempt gives a ``GraspResult`` of this grasp on this object at this pose, with
    readings of the documented shapes and ranges that the models' ``Readings`` accept."""
    with case.make() as world:
        results = run(world, case.attempts)
    for (grasp, pose), result in zip(case.attempts, results):
        assert isinstance(result, GraspResult)
        assert result.object == case.object and result.grasp == grasp.to_dict()
        assert result.object_pose == pytest.approx(list(pose), abs=1e-9)
        assert len(result.joint_angles) == len(hand.FLEX_JOINTS)
        assert all(math.isfinite(a) and -math.pi < a <= math.pi for a in result.joint_angles), result.joint_angles
        assert len(result.pad_contacts) == len(hand.PAD_LINKS) and all(isinstance(b, bool) for b in result.pad_contacts)
        assert isinstance(result.stable, bool) and (result.touched or not result.stable)  # nothing touched, nothing lifted
        assert math.isfinite(result.approach_depth) and result.approach_depth <= PREGRASP_DISTANCE + 1e-9
        assert result.approach_stop in APPROACH_STOPS
        assert math.isfinite(result.epsilon) and result.epsilon >= 0.0
        assert len(result.object_pose_after) == 3 and all(math.isfinite(v) for v in result.object_pose_after)
        assert len(result.palm_pose) == 7
        readings = Readings.from_result(result)
        assert readings.joint_angles.shape == (6,) and readings.pads.shape == (7,) and readings.approach.shape == ()
        assert torch.equal(readings.pads.bool(), torch.tensor(result.pad_contacts))
        assert GraspResult.from_dict(result.to_dict()) == result


def check_deterministic(case: WorldCase) -> None:
    """Two fresh worlds give the same results for the same attempts."""
    with case.make() as first, case.make() as second:
        a, b = run(first, case.attempts), run(second, case.attempts)
    assert [without_trajectory(r) for r in a] == [without_trajectory(r) for r in b]


BAD_CALLS = [
    ("a NaN pose", lambda g: (g, (math.nan, 0.0, 0.0)), {}, ValueError),
    ("an infinite pose", lambda g: (g, (0.0, math.inf, 0.0)), {}, ValueError),
    ("a batch of poses", lambda g: (g, torch.zeros(2, 3)), {}, ValueError),
    ("a pose of two numbers", lambda g: (g, (0.0, 0.0)), {}, ValueError),
    ("a grasp that is a dict", lambda g: (g.to_dict(), (0.0, 0.0, 0.0)), {}, TypeError),
    ("a negative trace_every", lambda g: (g, None), {"trace_every": -1}, ValueError),
    ("a trace_every that is a bool", lambda g: (g, None), {"trace_every": True}, ValueError),
]


def check_refuses_bad_input_before_anything(case: WorldCase) -> None:
    """Each bad call raises its error; none of them changes what the world does next."""
    grasp, pose = case.attempts[0]
    with case.make() as fresh:
        expected = without_trajectory(fresh.execute(grasp, Pose2D(*pose), allow_miss=True))
    with case.make() as world:
        for what, arguments, options, error in BAD_CALLS:
            bad_grasp, bad_pose = arguments(grasp)
            with pytest.raises(error):
                world.execute(bad_grasp, pose if bad_pose is None else bad_pose, allow_miss=True, **options)
        with pytest.raises(ValueError):
            world.check_object_pose((math.nan, 0.0, 0.0))
        assert world.check_object_pose(pose) == pytest.approx(pose)
        assert without_trajectory(world.execute(grasp, Pose2D(*pose), allow_miss=True)) == expected


def check_closes_cleanly(case: WorldCase) -> None:
    """``close`` twice is harmless; a closed world (also after ``with``) refuses to execute."""
    grasp, pose = case.attempts[0]
    world = case.make()
    world.close()
    world.close()
    with pytest.raises(RuntimeError, match="closed"):
        world.execute(grasp, Pose2D(*pose), allow_miss=True)
    with case.make() as world:
        pass
    with pytest.raises(RuntimeError, match="closed"):
        world.execute(grasp, Pose2D(*pose), allow_miss=True)


CHECKS = [check_is_a_world, check_results_hold_the_readings_in_range, check_deterministic, check_refuses_bad_input_before_anything,
          check_closes_cleanly]
