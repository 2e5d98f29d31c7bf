"""What the learned models predict at relative poses, and the readings they predict.

This is the contract between the GPs (``probgrasp.gp``) and inference (``probgrasp.model``,
``probgrasp.belief``, ``probgrasp.planning``): inference sees only ``Prediction`` tensors and
``Readings``; it never runs a GP itself.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch

NUM_JOINTS = 6  # flexion joints, probgrasp.sim.hand.FLEX_JOINTS order
NUM_PADS = 7  # tactile pads, probgrasp.sim.hand.PAD_LINKS order
NUM_FINGERS = 3  # joints 2f and 2f+1 belong to finger f
READING_SIZE = NUM_JOINTS + NUM_PADS


@dataclass
class Prediction:
    """Predictive distributions at a batch of relative poses ``r``, every field ``(*B, ...)``.

    A finger either closes to its limit touching nothing, or is stopped (by contact, or
    jammed); its two joint readings are a mixture of the two regimes:

    * ``closed_prob``: ``(*B, 3)``, probability that finger ``f`` closed to its limit;
    * ``closed_mean``, ``closed_scale``: ``(*B, 6)``, the Normal of a closed finger's joints
      (measured spread of the readings at the limit);
    * ``joint_mean``, ``joint_scale``, ``joint_df``: ``(*B, 6)``, the Student-t of a stopped
      finger's joints: GP mean, scale ``sqrt(GP variance + learned noise)``, learned degrees of
      freedom (heavy tails: the readings' residuals are not Gaussian, see the README);
    * ``pad_prob``: ``(*B, 7)``, probability that each pad touches;
    * ``stable_prob``: ``(*B,)``, probability that the shake test holds;
    * ``epsilon_mean``, ``epsilon_var``: ``(*B,)``, the Ferrari-Canny epsilon regression.
    """

    joint_mean: torch.Tensor
    joint_scale: torch.Tensor
    joint_df: torch.Tensor
    closed_prob: torch.Tensor
    closed_mean: torch.Tensor
    closed_scale: torch.Tensor
    pad_prob: torch.Tensor
    stable_prob: torch.Tensor
    epsilon_mean: torch.Tensor
    epsilon_var: torch.Tensor

    @property
    def batch_shape(self) -> torch.Size:
        return self.stable_prob.shape

    def map(self, fn) -> "Prediction":
        """Apply ``fn`` to every field (indexing, reshaping, moving)."""
        return Prediction(**{f.name: fn(getattr(self, f.name)) for f in fields(self)})


@dataclass
class Readings:
    """Sensor readings Z of one attempt, as tensors: ``joint_angles (*B, 6)``, ``pads (*B, 7)``
    (0./1.), and the shake-test outcome ``stable (*B,)`` (0./1.)."""

    joint_angles: torch.Tensor
    pads: torch.Tensor
    stable: torch.Tensor

    @classmethod
    def from_result(cls, result, dtype: torch.dtype = torch.float64) -> "Readings":
        """From a ``GraspResult`` (or anything with ``joint_angles``, ``pad_contacts``, ``stable``).

        NaN, infinite or wrongly sized readings raise ``ValueError``.
        """
        joints = torch.as_tensor(result.joint_angles, dtype=dtype)
        pads = torch.as_tensor([float(b) for b in result.pad_contacts], dtype=dtype)
        if joints.shape != (NUM_JOINTS,):
            raise ValueError(f"expected {NUM_JOINTS} joint angles, got shape {tuple(joints.shape)}")
        if pads.shape != (NUM_PADS,):
            raise ValueError(f"expected {NUM_PADS} pad contacts, got shape {tuple(pads.shape)}")
        if not torch.isfinite(joints).all():
            raise ValueError(f"joint angle readings must be finite, got {joints.tolist()}")
        return cls(joints, pads, torch.tensor(float(bool(result.stable)), dtype=dtype))

    def vector(self) -> torch.Tensor:
        """``(*B, 13)``: joint angles then pads, the value of a ``z_t`` site."""
        return torch.cat([self.joint_angles, self.pads], dim=-1)
