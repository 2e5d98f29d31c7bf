"""Worlds by name: ``"pybullet"`` (the simulator, the default), ``"mujoco"`` (the same attempt in
MuJoCo, with the optional ``mujoco`` package) or ``"replay:PATH"`` (the attempts recorded in a
file), as ``run_episode(world=...)`` and ``probgrasp demo --world`` take them.

Where none is named, the world is ``probgrasp.sim.installed.DEFAULT_WORLD``."""

from __future__ import annotations

from pathlib import Path

from probgrasp.sim.installed import require
from probgrasp.sim.protocol import World

WORLD_KINDS = ("pybullet", "mujoco", "replay")
WORLD_SPECS = "pybullet, mujoco, replay:PATH"  # for messages and help


def parse_world(spec: str) -> tuple[str, Path | None]:
    """``(kind, path)`` of a world spec: ``("pybullet", None)``, ``("mujoco", None)`` or
    ``("replay", PATH)``. ``ValueError`` for another kind or a replay without a path,
    ``FileNotFoundError`` for a replay file that is not there, ``ModuleNotFoundError`` for a
    simulator whose package is not installed (checked without importing it)."""
    if not isinstance(spec, str):
        raise ValueError(f"a world is a World or one of {WORLD_SPECS}, got {type(spec).__name__}: {spec!r}")
    kind, colon, rest = spec.partition(":")
    if kind in ("pybullet", "mujoco") and not colon:
        require(kind)
        return kind, None
    if kind == "replay":
        if not rest:
            raise ValueError(f"world {spec!r}: a replay needs the attempts file, replay:PATH")
        path = Path(rest)
        if not path.is_file():
            raise FileNotFoundError(f"world {spec!r}: no attempts file at {path}")
        return kind, path
    raise ValueError(f"unknown world {spec!r}; known: {WORLD_SPECS}")


def open_world(spec: str, object: str, seed: int = 0) -> World:
    """A new world of ``object`` from its spec (``parse_world``); ``seed`` seeds a simulator."""
    kind, path = parse_world(spec)
    if kind == "replay":
        from probgrasp.sim.replay import ReplayWorld

        return ReplayWorld(path, object=object)
    if kind == "mujoco":
        from probgrasp.sim.mujoco_world import MuJoCoWorld

        return MuJoCoWorld(object, seed=seed)
    from probgrasp.sim.world import GraspWorld

    return GraspWorld(object, seed=seed)
