"""Batched planar poses (SE(2)) and grasps.

Conventions: metres and radians; angles wrapped to ``(-pi, pi]``. A pose ``T_a_b`` maps
coordinates in frame ``b`` to frame ``a``: ``p_a = R(theta) p_b + (x, y)``. Composition is
``T_a_c = T_a_b * T_b_c`` (``T_a_b.compose(T_b_c)``).

Every function broadcasts over leading dimensions, so a ``(G, 1)`` batch of grasps against an
``(N,)`` batch of particles gives ``(G, N)`` relative poses without a Python loop.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch

from probgrasp import checks

APPROACHES = ("side", "top")
# The hand's spread joint range (probgrasp.sim.hand.SPREAD_LIMIT; not imported: pose must not
# load pybullet). A test checks the two agree.
SPREAD_LIMIT = math.pi
# A grasp's approach direction may be given unwrapped, but within a few hundred turns: beyond
# that float64 wrapping loses the angle (1e300 wraps to an arbitrary heading).
MAX_PSI = 1000.0  # rad


def wrap_angle(angle: torch.Tensor | float) -> torch.Tensor:
    """Wrap angles to ``(-pi, pi]``; any shape.

    >>> float(wrap_angle(3 * math.pi / 2))
    -1.5707963267948966
    """
    angle = _as_tensor(angle)
    wrapped = torch.remainder(angle + math.pi, 2 * math.pi) - math.pi  # [-pi, pi)
    return torch.where(wrapped <= -math.pi, wrapped + 2 * math.pi, wrapped)


def _as_tensor(value: Any) -> torch.Tensor:
    if isinstance(value, torch.Tensor):
        return value if value.is_floating_point() else value.to(torch.float64)
    return torch.as_tensor(value, dtype=torch.float64)


def _pose_field(value: Any, name: str) -> torch.Tensor:
    if isinstance(value, torch.Tensor):
        if value.dtype == torch.bool or value.is_complex():
            raise TypeError(f"{name} must be a real tensor, got dtype {value.dtype}")
        return _as_tensor(value)
    if isinstance(value, (str, bytes, bool, np.bool_, dict)) or value is None:
        raise TypeError(f"{name} must be a number, a sequence of numbers or a tensor, got {type(value).__name__}: {value!r}")
    if isinstance(value, numbers.Real) and not math.isfinite(value):  # a plain number is a user's: checked (cheap)
        raise ValueError(f"{name} must be finite, got {value!r}")
    try:
        t = torch.as_tensor(value, dtype=torch.float64)
    except (TypeError, ValueError, RuntimeError) as e:
        raise TypeError(f"{name} must be a number, a sequence of numbers or a tensor, got {type(value).__name__}: {value!r}") from e
    if isinstance(value, np.ndarray) and value.dtype == np.bool_:
        raise TypeError(f"{name} must be real numbers, got a boolean array")
    return t


@dataclass(frozen=True)
class Pose2D:
    """Planar poses ``(x, y, theta)``, batched: each field is a tensor of shape ``(...,)``.

    Python floats become float64 scalars; tensors keep their dtype. ``theta`` is wrapped on
    construction. A field given as a plain number must be finite; tensor fields are checked for
    type and shape only (poses of particle tensors are built in the hot paths, where a
    finiteness check would double the cost): where a pose enters from outside, its finiteness
    is checked there (``as_pose2d``, ``GraspSet.check``, the belief's prior draws).

    >>> T_world_hand = Pose2D(1.0, 0.0, math.pi / 2)
    >>> T_hand_obj = Pose2D(0.1, 0.0, 0.0)
    >>> T_world_hand.compose(T_hand_obj).as_tensor().tolist()  # doctest: +ELLIPSIS
    [1.0, 0.1..., 1.5707963267948966]
    """

    x: torch.Tensor
    y: torch.Tensor
    theta: torch.Tensor

    def __post_init__(self) -> None:
        # Types and shapes, and plain numbers' finiteness (cheap: Pose2D is built in hot paths);
        # tensors' finiteness is checked where poses enter from outside (``as_pose2d``).
        fields = {name: _pose_field(getattr(self, name), f"Pose2D.{name}") for name in ("x", "y", "theta")}
        try:
            x, y, theta = torch.broadcast_tensors(*fields.values())
        except RuntimeError:
            shapes = {name: tuple(t.shape) for name, t in fields.items()}
            raise ValueError(f"Pose2D fields must broadcast to one shape, got shapes {shapes}") from None
        object.__setattr__(self, "x", x)
        object.__setattr__(self, "y", y)
        object.__setattr__(self, "theta", wrap_angle(theta))

    # -- construction and conversion ---------------------------------------------------------
    @classmethod
    def from_tensor(cls, poses: torch.Tensor) -> "Pose2D":
        """From a ``(..., 3)`` tensor of ``(x, y, theta)`` rows."""
        poses = _as_tensor(poses)
        if poses.shape[-1:] != (3,):
            raise ValueError(f"expected a (..., 3) tensor of (x, y, theta), got shape {tuple(poses.shape)}")
        return cls(poses[..., 0], poses[..., 1], poses[..., 2])

    @classmethod
    def identity(cls, shape: tuple[int, ...] = (), dtype: torch.dtype = torch.float64) -> "Pose2D":
        zeros = torch.zeros(shape, dtype=dtype)
        return cls(zeros, zeros, zeros)

    def as_tensor(self) -> torch.Tensor:
        """``(..., 3)`` tensor of ``(x, y, theta)``."""
        return torch.stack([self.x, self.y, self.theta], dim=-1)

    @property
    def shape(self) -> torch.Size:
        return self.x.shape

    def __getitem__(self, index) -> "Pose2D":
        return Pose2D(self.x[index], self.y[index], self.theta[index])

    def tolist(self) -> list:
        return self.as_tensor().tolist()

    def is_finite(self) -> torch.Tensor:
        """Boolean tensor ``(...,)``: every field finite."""
        return torch.isfinite(self.as_tensor()).all(dim=-1)

    # -- group operations --------------------------------------------------------------------
    def compose(self, other: "Pose2D") -> "Pose2D":
        """``self * other`` (apply ``other`` in this pose's frame); broadcasts."""
        c, s = torch.cos(self.theta), torch.sin(self.theta)
        return Pose2D(
            self.x + c * other.x - s * other.y,
            self.y + s * other.x + c * other.y,
            self.theta + other.theta,
        )

    __mul__ = compose

    def inverse(self) -> "Pose2D":
        """``self^-1`` such that ``self * self^-1`` is the identity."""
        c, s = torch.cos(self.theta), torch.sin(self.theta)
        return Pose2D(-c * self.x - s * self.y, s * self.x - c * self.y, -self.theta)

    def relative_to(self, frame: "Pose2D") -> "Pose2D":
        """This pose seen from ``frame``: ``frame^-1 * self``; broadcasts."""
        return relative_pose(frame, self)

    def transform_points(self, points: torch.Tensor) -> torch.Tensor:
        """Map ``(..., P, 2)`` points from this pose's frame to its parent frame.

        The pose's batch shape must broadcast against ``points.shape[:-2]``.
        """
        c, s = torch.cos(self.theta)[..., None], torch.sin(self.theta)[..., None]
        px, py = points[..., 0], points[..., 1]
        return torch.stack([self.x[..., None] + c * px - s * py, self.y[..., None] + s * px + c * py], dim=-1)


def as_pose2d(value: Any, name: str = "pose") -> Pose2D:
    """One scalar pose from a ``Pose2D``, a sequence of three numbers ``(x, y, theta)``, a
    ``(3,)`` tensor or array, or a dict with keys ``x``, ``y``, ``theta``.

    Raises ``TypeError`` or ``ValueError`` naming ``name`` and what it got (a batch, the wrong
    length, a non-number, NaN or infinity).
    """
    if isinstance(value, Pose2D):
        pose = value
    else:
        if isinstance(value, dict):
            missing = [k for k in ("x", "y", "theta") if k not in value]
            if missing or len(value) != 3:
                raise ValueError(f"{name} as a dict needs exactly the keys x, y, theta; got {sorted(value)}")
            value = [value["x"], value["y"], value["theta"]]
        if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
            raise TypeError(f"{name} must be a Pose2D, (x, y, theta) or a (3,) tensor, got {type(value).__name__}: {value!r}")
        if any(isinstance(v, (bool, str, bytes)) for v in (value.tolist() if hasattr(value, "tolist") else value)):
            raise TypeError(f"{name} must hold three numbers, got {value!r}")
        try:
            t = torch.as_tensor(value, dtype=torch.float64)
        except (TypeError, ValueError, RuntimeError) as e:
            raise TypeError(f"{name} must hold three numbers (x, y, theta), got {value!r}") from e
        if t.shape != (3,):
            raise ValueError(f"{name} must be three numbers (x, y, theta), got shape {tuple(t.shape)}: {value!r}")
        pose = Pose2D(t[0], t[1], t[2])
    if pose.shape != ():
        raise ValueError(f"{name} must be one pose, got a batch of shape {tuple(pose.shape)}")
    if not bool(pose.is_finite()):
        raise ValueError(f"{name} must be finite, got {pose.tolist()}")
    return pose


def relative_pose(frame: Pose2D, pose: Pose2D) -> Pose2D:
    """``frame^-1 * pose``: ``pose`` expressed in ``frame``; broadcasts, e.g. ``(G, 1)`` frames
    against ``(N,)`` poses give ``(G, N)``."""
    dx, dy = pose.x - frame.x, pose.y - frame.y
    c, s = torch.cos(frame.theta), torch.sin(frame.theta)
    return Pose2D(c * dx + s * dy, -s * dx + c * dy, pose.theta - frame.theta)


@dataclass(frozen=True)
class Grasp:
    """One planned grasp, in the world (table) frame.

    ``(x, y)`` is where the hand's grasp centre (the point the closed fingers surround) should
    end up, and ``psi`` the direction the hand approaches along: the hand frame's x axis points
    along the approach, so ``r = G^-1 * O`` has ``r.x > 0`` when the object sits beyond the
    grasp centre and ``r.y`` is its lateral offset. ``approach`` is ``"side"`` (palm vertical,
    moving horizontally along ``psi``) or ``"top"`` (palm down, descending; ``psi`` then orients
    the fingers). ``spread`` is the BH8 spread preshape in radians (0: fingers 1 and 2 side by
    side, opposite finger 3; pi/2: T; pi: fingers 1 and 2 opposite each other... see
    ``probgrasp.sim.hand``).

    For an object at ``O``, ``Grasp(O.x, O.y, psi)`` is a centred grasp from ``psi``. ``x``,
    ``y``, ``psi`` and ``spread`` are finite real numbers; ``|psi| <= MAX_PSI`` (1000 rad), wrapped
    to ``(-pi, pi]``.
    """

    x: float
    y: float
    psi: float
    approach: str = "side"
    spread: float = 0.0

    def __post_init__(self) -> None:
        for name in ("x", "y", "psi", "spread"):
            object.__setattr__(self, name, checks.real(getattr(self, name), f"Grasp.{name}"))
        checks.real(self.psi, "Grasp.psi", -MAX_PSI, MAX_PSI)
        if not isinstance(self.approach, str) or self.approach not in APPROACHES:
            raise ValueError(f"unknown approach {self.approach!r}: Grasp.approach must be one of {', '.join(APPROACHES)}")
        if not 0.0 <= self.spread <= SPREAD_LIMIT:
            raise ValueError(f"Grasp.spread must be within the hand's spread joint limits [0, {SPREAD_LIMIT:.4f}] rad, got {self.spread!r}")
        object.__setattr__(self, "psi", float(wrap_angle(self.psi)))

    @property
    def pose(self) -> Pose2D:
        """``T_world_grasp`` as a scalar ``Pose2D``."""
        return Pose2D(self.x, self.y, self.psi)

    def relative(self, object_pose: Pose2D) -> Pose2D:
        """``r = G^-1 * O``: the object pose in this grasp's frame; broadcasts over ``O``."""
        return relative_pose(self.pose, object_pose)

    @classmethod
    def from_relative(cls, object_pose: Pose2D, pose_in_object: Pose2D, approach: str = "side", spread: float = 0.0) -> "Grasp":
        """The grasp whose pose in the object's frame is ``pose_in_object`` (scalar poses)."""
        world = object_pose.compose(pose_in_object)
        return cls(float(world.x), float(world.y), float(world.theta), approach, spread)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "Grasp":
        """From ``to_dict``'s keys: ``x``, ``y``, ``psi`` (required), ``approach``, ``spread``."""
        if not isinstance(data, dict):
            raise TypeError(f"a grasp dict must be a dict, got {type(data).__name__}: {data!r}")
        fields = ("x", "y", "psi", "approach", "spread")
        missing = [k for k in fields[:3] if k not in data]
        unknown = sorted(str(k) for k in data if k not in fields)
        if missing or unknown:
            raise ValueError(f"a grasp dict needs the keys x, y, psi (optional: approach, spread); missing {missing}, unknown {unknown}")
        return cls(**data)


def wrap_symmetric(angle: torch.Tensor | float, symmetry: int) -> torch.Tensor:
    """Angle differences modulo an object's rotational symmetry: wrapped to ``(-pi/k, pi/k]`` for
    ``symmetry = k >= 1`` (``k = 1``: ``wrap_angle``); all zero for ``k = 0`` (full rotational
    symmetry: every heading looks the same)."""
    angle = _as_tensor(angle)
    if symmetry == 0:
        return torch.zeros_like(angle)
    return wrap_angle(symmetry * angle) / symmetry


@dataclass
class GraspSet:
    """``G`` grasps as tensors: ``poses`` a ``Pose2D`` of shape ``(G,)``; ``approach`` a list of
    ``G`` strings, each ``side`` or ``top``. Spread is 0 (the models' grasp types).

    Construction checks types, lengths and approaches (cheap: the planners build sets in their
    loops); ``check`` also asks for at least one grasp and finite poses, where a set enters from
    outside (``Planner.decide(grasps=...)``, ``expected_stability``, ``expected_entropy``)."""

    poses: Pose2D
    approach: list[str]

    def __post_init__(self) -> None:
        if not isinstance(self.poses, Pose2D) or self.poses.x.ndim != 1:
            shape = tuple(self.poses.shape) if isinstance(self.poses, Pose2D) else type(self.poses).__name__
            raise TypeError(f"GraspSet.poses must be a Pose2D of shape (G,), got {shape}")
        if not isinstance(self.approach, list) or len(self.approach) != self.poses.shape[0]:
            got = len(self.approach) if isinstance(self.approach, list) else type(self.approach).__name__
            raise ValueError(f"GraspSet.approach must be a list of one approach per pose ({self.poses.shape[0]}), got {got}")
        if not set(self.approach) <= set(APPROACHES):
            raise ValueError(f"GraspSet.approach must hold {', '.join(APPROACHES)} only, got {sorted(map(str, set(self.approach)))}")

    def check(self, name: str = "grasps") -> "GraspSet":
        """This set if it holds at least one grasp and every pose is finite, else ``ValueError``
        naming ``name`` and the first bad grasp."""
        if len(self) == 0:
            raise ValueError(f"{name} must hold at least one grasp, got an empty GraspSet")
        finite = self.poses.is_finite()
        if not bool(finite.all()):
            i = int((~finite).nonzero()[0])
            raise ValueError(f"{name}[{i}] has a pose that is not finite: (x, y, psi) = {self.poses[i].tolist()}")
        return self

    def __len__(self) -> int:
        return len(self.approach)

    def grasp(self, index: int) -> Grasp:
        p = self.poses[index]
        return Grasp(float(p.x), float(p.y), float(p.theta), approach=self.approach[index])

    def relative(self, poses: torch.Tensor) -> torch.Tensor:
        """``r = G^-1 * O`` for every grasp and particle: poses ``(N, 3)`` -> ``(G, N, 3)``."""
        frames = Pose2D(self.poses.x[:, None], self.poses.y[:, None], self.poses.theta[:, None])
        return relative_pose(frames, Pose2D.from_tensor(poses)).as_tensor()

    def types(self) -> dict[str, torch.Tensor]:
        """Indices ``(G_type,)`` of the grasps of each approach type."""
        out: dict[str, list[int]] = {}
        for i, a in enumerate(self.approach):
            out.setdefault(a, []).append(i)
        return {a: torch.tensor(ix) for a, ix in out.items()}

    @classmethod
    def from_grasps(cls, grasps: list[Grasp]) -> "GraspSet":
        t = lambda v: torch.tensor(v, dtype=torch.float64)  # noqa: E731
        return cls(Pose2D(t([g.x for g in grasps]), t([g.y for g in grasps]), t([g.psi for g in grasps])), [g.approach for g in grasps])
