"""The simulators this environment has, for the tests that need one.

PyBullet has wheels for CPython 3.11 and older only; where it is missing, the tests that need it
skip and those that need a simulator, any simulator, make their grasps in MuJoCo (``SIMULATOR``).
"""

import importlib.util

import pytest

HAS_PYBULLET = importlib.util.find_spec("pybullet") is not None
HAS_MUJOCO = importlib.util.find_spec("mujoco") is not None
PYBULLET_REASON = "the pybullet package is not installed (it has wheels for CPython 3.11 and older)"
MUJOCO_REASON = "the mujoco package is not installed (pip install probgrasp[mujoco])"

needs_pybullet = pytest.mark.skipif(not HAS_PYBULLET, reason=PYBULLET_REASON)
needs_mujoco = pytest.mark.skipif(not HAS_MUJOCO, reason=MUJOCO_REASON)

# Where a test makes grasps when any simulator will do: PyBullet, the package's default, if it is here.
SIMULATOR = "pybullet" if HAS_PYBULLET else "mujoco"
needs_a_simulator = pytest.mark.skipif(not (HAS_PYBULLET or HAS_MUJOCO), reason="neither pybullet nor mujoco is installed")


def world_class():
    """The class of ``SIMULATOR``'s world: ``GraspWorld`` or ``MuJoCoWorld``."""
    if SIMULATOR == "pybullet":
        from probgrasp.sim.world import GraspWorld

        return GraspWorld
    from probgrasp.sim.mujoco_world import MuJoCoWorld

    return MuJoCoWorld
