"""The simulators' packages: which are installed, the world used where none is named, and what
to say when one is missing (checked without importing them).

PyBullet has wheels for CPython 3.11 and older only, and probgrasp installs without it on a newer
Python: there ``DEFAULT_WORLD``, the world every command and ``run_episode`` use when none is
named, is MuJoCo (the ``mujoco`` extra). Every result records the world it was made in.
"""

from __future__ import annotations

import importlib.util

INSTALL = {"pybullet": "pip install pybullet (it has wheels for CPython 3.11 and older)", "mujoco": "pip install probgrasp[mujoco]"}
MUJOCO_MISSING = f"world 'mujoco' needs the mujoco package, which is not installed: {INSTALL['mujoco']}"
PYBULLET_MISSING = ("world 'pybullet' needs the pybullet package, which is not installed (it has wheels for CPython 3.11 and "
                    "older): use --world mujoco (pip install probgrasp[mujoco]), or pip install pybullet")
MISSING = {"pybullet": PYBULLET_MISSING, "mujoco": MUJOCO_MISSING}
# PyBullet where it is installed (the shipped models were learned there), else MuJoCo where that is.
DEFAULT_WORLD = "mujoco" if importlib.util.find_spec("pybullet") is None and importlib.util.find_spec("mujoco") is not None else "pybullet"


def require(package: str, why: str | None = None) -> None:
    """A ``ModuleNotFoundError`` saying what to do if a simulator's ``package`` (``"pybullet"``,
    ``"mujoco"``) is not installed, checked without importing it; ``why``, a step that needs it
    (else: its world)."""
    if importlib.util.find_spec(package) is not None:
        return
    if why is None:
        raise ModuleNotFoundError(MISSING[package], name=package)
    raise ModuleNotFoundError(f"{why}, and {package} is not installed: {INSTALL[package]}", name=package)
