"""Batched forward kinematics of the hand (pytorch-kinematics on the same URDF PyBullet loads).

Joint vectors follow ``JOINT_ORDER``: the two spread joints and the six flexion joints as
pytorch-kinematics orders them. ``HandKinematics.from_readings`` builds that vector from a
spread preshape and the six flexion angles of ``GraspResult.joint_angles``.
"""

from __future__ import annotations

from functools import cached_property

import pytorch_kinematics as pk
import torch

from probgrasp.sim.hand import FLEX_JOINTS, HAND_URDF, PAD_FRAMES, TIP_FRAMES


class HandKinematics:
    """Pad and fingertip frames in the palm frame, batched over joint configurations.

    >>> kin = HandKinematics()
    >>> th = kin.from_readings(torch.zeros(4), torch.zeros(4, 6))
    >>> kin.frame_positions(th, ["f3_tip"]).shape
    torch.Size([4, 1, 3])
    """

    def __init__(self, urdf_path=HAND_URDF, dtype: torch.dtype = torch.float64):
        self.chain = pk.build_chain_from_urdf(open(urdf_path).read()).to(dtype=dtype)
        self.dtype = dtype

    @cached_property
    def joint_order(self) -> list[str]:
        return self.chain.get_joint_parameter_names()

    def from_readings(self, spread: torch.Tensor, flex: torch.Tensor) -> torch.Tensor:
        """``(B, 8)`` joint vector from ``spread (B,)`` and ``flex (B, 6)`` (``FLEX_JOINTS`` order)."""
        spread = torch.as_tensor(spread, dtype=self.dtype)
        flex = torch.as_tensor(flex, dtype=self.dtype)
        if flex.shape[-1] != len(FLEX_JOINTS):
            raise ValueError(f"expected {len(FLEX_JOINTS)} flexion angles, got shape {tuple(flex.shape)}")
        columns = {name: flex[..., k] for k, name in enumerate(FLEX_JOINTS)}
        columns["f1_spread"] = columns["f2_spread"] = spread.expand(flex.shape[:-1])
        return torch.stack([columns[name] for name in self.joint_order], dim=-1)

    def frames(self, th: torch.Tensor, names=PAD_FRAMES + TIP_FRAMES) -> torch.Tensor:
        """``T_palm_frame`` as ``(B, F, 4, 4)`` for joint vectors ``th (B, 8)``."""
        transforms = self.chain.forward_kinematics(torch.as_tensor(th, dtype=self.dtype))
        return torch.stack([transforms[name].get_matrix() for name in names], dim=1)

    def frame_positions(self, th: torch.Tensor, names=PAD_FRAMES + TIP_FRAMES) -> torch.Tensor:
        """Frame origins in the palm frame, ``(B, F, 3)``."""
        return self.frames(th, names)[..., :3, 3]
