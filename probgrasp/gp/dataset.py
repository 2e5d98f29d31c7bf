"""Simulated grasp data for the learned models: relative poses and what the hand sensed.

Relative poses ``r = G^-1 * O`` are sampled per grasp type from a documented mixture: a
fraction ``CORE_FRACTION`` Gaussian (``CORE_SIGMA``) around the centred grasp, where outcomes
change fastest, and the rest uniform over ``|x|, |y| <= POSITION_RANGE``; ``theta`` uniform on the
circle in both. The uniform part reaches far beyond where any finger can touch (120 mm: the
open hand spans about 100 mm either side of its grasp centre), so that the models learn what a
miss looks like instead of extrapolating their constant mean: a particle that predicts a touch
where the hand touched nothing (or the reverse) must be unlikely. (The large prior has 25 mm per
axis; a grasp placed at one particle and an object at another differ by about sqrt(2) of that.)
"""

from __future__ import annotations

import hashlib
import io
import math
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from probgrasp.io import atomic_write

POSITION_RANGE = 0.12  # m, half-width of the uniform part
CORE_SIGMA = 0.025  # m, the Gaussian part
CORE_FRACTION = 0.4
# GraspResult.approach_stop as integer codes.
APPROACH_STOPS = ("reached", "table", "object")


def sample_relative_poses(num: int, rng: np.random.Generator) -> np.ndarray:
    """``(num, 3)`` relative poses ``(x, y, theta)`` from the training mixture."""
    core = rng.random(num) < CORE_FRACTION
    xy = np.where(core[:, None], rng.normal(0.0, CORE_SIGMA, (num, 2)), rng.uniform(-POSITION_RANGE, POSITION_RANGE, (num, 2)))
    xy = np.clip(xy, -POSITION_RANGE, POSITION_RANGE)
    theta = rng.uniform(-math.pi, math.pi, num)
    return np.column_stack([xy, theta])


@dataclass
class GraspDataset:
    """Arrays over ``n`` simulated grasps of one object and grasp type.

    ``relative (n, 3)``, ``joint_angles (n, 6)``, ``pads (n, 7)`` (0/1), ``stable (n,)`` (0/1),
    ``epsilon (n,)``, ``approach_shortfall (n,)`` (metres short of the grasp point where the guarded
    approach stopped), ``approach_stop (n,)`` (index into ``APPROACH_STOPS``: why it stopped),
    ``displacement (n, 3)`` (object pose after minus before, for the transition model).
    """

    relative: np.ndarray
    joint_angles: np.ndarray
    pads: np.ndarray
    stable: np.ndarray
    epsilon: np.ndarray
    approach_shortfall: np.ndarray
    approach_stop: np.ndarray
    displacement: np.ndarray

    def __len__(self) -> int:
        return len(self.relative)

    def readings(self):
        """The grasps' readings as float64 ``Readings`` of batch ``(n,)``."""
        import torch

        from probgrasp.gp.prediction import Readings

        return Readings(*(torch.as_tensor(v, dtype=torch.float64) for v in (self.joint_angles, self.pads, self.approach_shortfall, self.stable)))

    @classmethod
    def from_results(cls, relative: np.ndarray, results) -> "GraspDataset":
        after = np.array([r.object_pose_after for r in results])
        before = np.array([r.object_pose for r in results])
        shift = after - before
        shift[:, 2] = (shift[:, 2] + math.pi) % (2 * math.pi) - math.pi
        return cls(
            relative=np.asarray(relative, dtype=np.float64),
            joint_angles=np.array([r.joint_angles for r in results], dtype=np.float64),
            pads=np.array([r.pad_contacts for r in results], dtype=np.float64),
            stable=np.array([r.stable for r in results], dtype=np.float64),
            epsilon=np.array([r.epsilon for r in results], dtype=np.float64),
            approach_shortfall=np.array([r.approach_shortfall for r in results], dtype=np.float64),
            approach_stop=np.array([APPROACH_STOPS.index(r.approach_stop) for r in results], dtype=np.int64),
            displacement=shift,
        )

    def subset(self, index) -> "GraspDataset":
        return GraspDataset(**{f.name: getattr(self, f.name)[index] for f in fields(self)})

    def to_bytes(self) -> bytes:
        buffer = io.BytesIO()
        np.savez_compressed(buffer, **{f.name: getattr(self, f.name) for f in fields(self)})
        return buffer.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> "GraspDataset":
        with np.load(io.BytesIO(data)) as arrays:
            return cls(**{f.name: arrays[f.name] for f in fields(cls)})

    def digest(self) -> str:
        """sha256 over the arrays' bytes (not the compressed file), for the sidecar."""
        h = hashlib.sha256()
        for f in fields(self):
            h.update(np.ascontiguousarray(getattr(self, f.name)).tobytes())
        return h.hexdigest()

    def save(self, path: Path) -> None:
        atomic_write(path, self.to_bytes())

    @classmethod
    def load(cls, path: Path) -> "GraspDataset":
        return cls.from_bytes(Path(path).read_bytes())
