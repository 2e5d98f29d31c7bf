"""The grasp world in MuJoCo: the same attempt as the PyBullet ``GraspWorld``, in another simulator.

The procedure is ``probgrasp.sim.procedure``'s, step for step as ``probgrasp.sim.world`` describes
it: settle the object, sweep the free part of the approach kinematically (``mj_geomDistance``),
run the guarded stretch in dynamics, close with the BH8 coupling (``procedure.FingerCloser``),
read, squeeze, lift and shake, judge, release. Readings are in the same frames and units: the
six flexion angles (radians), which of the seven links touch the object (a pad reads a touch
when its link is in contact, as in PyBullet), the contacts (world points, normals into the
object, normal forces in newtons).

Where MuJoCo differs (``probgrasp.sim.mujoco_scene``): the palm hangs on a weld to a mocap arm,
gravity-compensated and without PyBullet's 400 N cap on the constraint; the hand leaves after a
failed attempt by being moved far away (PyBullet removes it); the physics runs at
``DT / SUBSTEPS`` under each control step of ``DT``. The learned models are per world: those
learned in PyBullet do not describe MuJoCo's readings.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from probgrasp import checks
from probgrasp.pose import Grasp, Pose2D
from probgrasp.sim import hand, procedure
from probgrasp.sim.mujoco_scene import ARM_BODY, OBJECT_BODY, SUBSTEPS, TABLE_GEOM, build_model, wxyz_to_xyzw, xyzw_to_wxyz
from probgrasp.sim.objects import ObjectSpec, get_object
from probgrasp.sim.procedure import (
    APPROACH_SPEED, CLOSING_TORQUE_FRACTION, DT, GUARD_DISTANCE, MAX_CLOSE_STEPS, MAX_JOINT_NOISE_STD, PARK_HEIGHT, SETTLE_STEPS,
    SQUEEZE_DELTA, SQUEEZE_STEPS, STABLE_MAX_TILT, SWEEP_STEP, TABLE_BACKOFF, FingerCloser, hand_rotation, quat_from_matrix, tilt)
from probgrasp.sim.result import PREGRASP_DISTANCE, GraspResult

AWAY = (0.0, 0.0, 50.0)  # where the hand goes when it is taken away after a failed attempt


class MuJoCoWorld:
    """A MuJoCo world (one compiled model and its data) in which grasps are executed; a
    ``probgrasp.sim.protocol.World``.

    >>> world = MuJoCoWorld("box", seed=0)  # doctest: +SKIP
    >>> result = world.execute(Grasp(0.0, 0.0, 0.0), Pose2D(0.0, 0.0, 0.0))  # doctest: +SKIP

    ``seed`` and ``joint_noise_std`` as for ``GraspWorld``: MuJoCo is deterministic, so the
    same seed and inputs give an identical ``GraspResult``.
    """

    kind = "mujoco"  # its world spec (``probgrasp.sim.worlds``): the world models learned in it name

    def __init__(self, object: str = "box", seed: int = 0, joint_noise_std: float = 0.0):
        self.spec: ObjectSpec = get_object(object)
        self.seed = checks.seed(seed)
        self.joint_noise_std = checks.real(joint_noise_std, "joint_noise_std", 0.0, MAX_JOINT_NOISE_STD)
        self._rng = np.random.default_rng(self.seed)
        self.model = build_model(self.spec)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._joint = {p.joint: m.joint(p.joint).qposadr[0] for p in hand.parts() if p.kind == "revolute"}
        self._actuator = {name: m.actuator(name).id for name in self._joint}
        self._flex = list(hand.FLEX_JOINTS)
        self._object_qpos = m.joint(m.body(OBJECT_BODY).jntadr[0]).qposadr[0]
        self._object_body = m.body(OBJECT_BODY).id
        self._arm = m.body_mocapid[m.body(ARM_BODY).id]
        self._palm_body = m.body("palm").id
        self._palm_qpos, self._palm_qvel = m.joint("palm").qposadr[0], m.joint("palm").dofadr[0]
        self._hand_geoms = {g: m.body(m.geom_bodyid[g]).name for g in range(m.ngeom) if m.geom_bodyid[g] not in (0, self._object_body)}
        self._object_geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == self._object_body]
        self._table_geom = m.geom(TABLE_GEOM).id
        self._link_joint = {p.name: p.joint for p in hand.parts() if p.kind == "revolute"}  # a link -> the joint that moves it
        self._efforts = {p.joint: p.effort for p in hand.parts() if p.kind == "revolute"}
        self._trace_every, self._trajectory = 0, []

    @property
    def object_name(self) -> str:
        return self.spec.name

    # -- lifetime ----------------------------------------------------------------------------
    def close(self) -> None:
        self.model = self.data = None

    def __enter__(self) -> "MuJoCoWorld":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- input checks ------------------------------------------------------------------------
    def check_object_pose(self, object_pose) -> tuple[float, float, float]:
        """``(x, y, theta)`` floats of one pose (``Pose2D``, sequence or tensor); NaN, inf,
        batched or off-table poses raise."""
        return procedure.check_object_pose(self.spec, object_pose)

    def check_grasp(self, grasp: Grasp, object_pose: tuple[float, float, float], reach: bool = True) -> None:
        """Refuse a grasp the hand cannot carry out on this object (``procedure.check_grasp``)."""
        procedure.check_grasp(self.spec, grasp, object_pose, reach)

    # -- the scene ---------------------------------------------------------------------------
    def _reset(self, x: float, y: float, theta: float, grasp: Grasp) -> None:
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[self._object_qpos:self._object_qpos + 7] = [x, y, 1e-4, math.cos(theta / 2), 0.0, 0.0, math.sin(theta / 2)]
        self.R_palm = hand_rotation(grasp)
        self._palm_quat = xyzw_to_wxyz(quat_from_matrix(self.R_palm))
        d.mocap_quat[self._arm] = self._palm_quat
        self._place_palm(self._palm_position(grasp, 0.0), teleport=True)
        self._targets = {j: 0.0 for j in self._flex} | {j: grasp.spread for j in hand.SPREAD_JOINTS}
        for j in hand.SPREAD_JOINTS:
            d.qpos[self._joint[j]] = grasp.spread
        self._set_torques(CLOSING_TORQUE_FRACTION)
        self._steps = 0
        mujoco.mj_forward(m, d)

    def _set_torques(self, fraction: float) -> None:
        """Flexion motors at ``fraction`` of their limits, the spread motors at theirs."""
        for joint, effort in self._efforts.items():
            limit = effort * (fraction if joint in self._flex else 1.0)
            self.model.actuator_forcerange[self._actuator[joint]] = (-limit, limit)

    def _palm_position(self, grasp: Grasp, depth: float) -> list[float]:
        return procedure.palm_position(self.spec, grasp, self.R_palm, depth)

    def _place_palm(self, position, teleport: bool = False) -> None:
        """Move the arm to ``position`` (the palm follows through the weld); ``teleport``: put
        the palm there too, at rest (the kinematic sweep, taking the hand away)."""
        d = self.data
        d.mocap_pos[self._arm] = position
        if teleport:
            d.qpos[self._palm_qpos:self._palm_qpos + 7] = [*position, *self._palm_quat]
            d.qvel[self._palm_qvel:self._palm_qvel + 6] = 0.0

    def _step(self, n: int = 1, trace: bool = True) -> None:
        m, d = self.model, self.data
        for _ in range(n):
            for joint, target in self._targets.items():
                d.ctrl[self._actuator[joint]] = target
            mujoco.mj_step(m, d, nstep=SUBSTEPS)
            self._steps += 1
            if trace and self._trace_every and self._steps % self._trace_every == 0:
                self._trajectory.append(self._frame())

    def _frame(self) -> dict:
        """The scene now: the object frame's pose, the palm's pose and the flexion angles."""
        d = self.data
        return {"t": self._steps * DT, "object": [float(v) for v in (*d.xpos[self._object_body], *wxyz_to_xyzw(d.xquat[self._object_body]))],
                "palm": self._palm_pose(), "joints": [float(v) for v in self._joint_positions()]}

    def _palm_pose(self) -> list[float]:
        """The palm's world position and xyzw quaternion."""
        d = self.data
        return [float(v) for v in (*d.xpos[self._palm_body], *wxyz_to_xyzw(d.xquat[self._palm_body]))]

    def _joint_positions(self) -> np.ndarray:
        return np.array([self.data.qpos[self._joint[j]] for j in self._flex])

    def _object_state(self) -> tuple[np.ndarray, np.ndarray]:
        """The object frame's origin ``(3,)`` and rotation ``(3, 3)``."""
        return self.data.xpos[self._object_body].copy(), self.data.xmat[self._object_body].reshape(3, 3).copy()

    def _object_pose2d(self) -> tuple[list[float], bool]:
        position, R = self._object_state()
        return [float(position[0]), float(position[1]), math.atan2(R[1, 0], R[0, 0])], tilt(R) < STABLE_MAX_TILT

    # -- contacts ----------------------------------------------------------------------------
    def _hand_contacts(self, other: set[int]):
        """``(contact index, hand link name, the hand's geom is geom1)`` of each contact between
        a hand link and a geom in ``other``."""
        for i in range(self.data.ncon):
            g1, g2 = int(self.data.contact.geom1[i]), int(self.data.contact.geom2[i])
            if g1 in self._hand_geoms and g2 in other:
                yield i, self._hand_geoms[g1], True
            elif g2 in self._hand_geoms and g1 in other:
                yield i, self._hand_geoms[g2], False

    def _touching_links(self) -> set[str]:
        return {link for _, link, _ in self._hand_contacts(set(self._object_geoms))}

    def _touches_table(self) -> bool:
        return any(True for _ in self._hand_contacts({self._table_geom}))

    def _contacts(self) -> dict:
        """Contacts between hand and object: links, world points, normals into the object,
        normal forces (``mj_contactForce``, in the contact frame whose x axis is the normal
        from geom1 to geom2)."""
        out = {"links": [], "points": [], "normals": [], "forces": []}
        wrench = np.zeros(6)
        for i, link, hand_first in self._hand_contacts(set(self._object_geoms)):
            contact = self.data.contact[i]
            mujoco.mj_contactForce(self.model, self.data, i, wrench)
            normal = contact.frame[:3] if hand_first else -contact.frame[:3]
            out["links"].append(link)
            out["points"].append([float(v) for v in contact.pos])
            out["normals"].append([float(v) for v in normal])
            out["forces"].append(float(wrench[0]))
        return out

    def _near(self, geoms, distance: float) -> bool:
        """Whether a hand geom is within ``distance`` of one of ``geoms`` (at the current
        kinematics; ``mj_geomDistance`` returns its cap, above ``distance``, for anything further)."""
        return any(mujoco.mj_geomDistance(self.model, self.data, h, g, distance + GUARD_DISTANCE, None) <= distance
                   for h in self._hand_geoms for g in geoms)

    # -- the attempt -------------------------------------------------------------------------
    def _approach(self, grasp: Grasp) -> tuple[float, str]:
        """Guarded approach, as ``GraspWorld._approach``: the depth reached and why it stopped."""
        m, d = self.model, self.data
        full = PREGRASP_DISTANCE

        def clear(depth: float) -> bool:
            self._place_palm(self._palm_position(grasp, depth), teleport=True)
            mujoco.mj_kinematics(m, d)
            return not (self._near(self._object_geoms, GUARD_DISTANCE) or self._near([self._table_geom], 0.0))

        start = 0.0
        while not clear(start):
            start -= SWEEP_STEP
            if start < -full:
                raise ValueError("the hand collides with the object or the table wherever it starts along this approach")
        lo, hi = start, full
        for depth in np.arange(start + SWEEP_STEP, full + SWEEP_STEP / 2, SWEEP_STEP):
            if not clear(min(depth, full)):
                hi = min(depth, full)
                break
            lo = min(depth, full)
        while hi - lo > 1e-3:
            mid = (lo + hi) / 2
            lo, hi = (mid, hi) if clear(mid) else (lo, mid)
        depth = lo
        self._place_palm(self._palm_position(grasp, depth), teleport=True)
        mujoco.mj_forward(m, d)
        step = APPROACH_SPEED * DT
        while depth < full:
            depth = min(full, depth + step)
            self._place_palm(self._palm_position(grasp, depth))
            self._step()
            if self._touching_links():
                return depth, "object"
            if self._touches_table():
                depth -= TABLE_BACKOFF
                self._place_palm(self._palm_position(grasp, depth))
                self._step(SETTLE_STEPS // 2)
                return depth, "table"
        return depth, "reached"

    def _close_fingers(self) -> None:
        closer = FingerCloser((f"{f}_j1", f"{f}_j2") for f in hand.FINGERS)
        for _ in range(MAX_CLOSE_STEPS):
            touching = {self._link_joint[link] for link in self._touching_links() if link in self._link_joint}
            q = dict(zip(self._flex, self._joint_positions()))
            if closer.update(q, touching, self._targets):
                break
            self._step()

    def _epsilon(self) -> float:
        origin, R = self._object_state()
        return procedure.contact_epsilon(self._contacts(), origin + R @ np.array([0.0, 0.0, self.spec.height / 2]), self.spec)

    def _lift_and_shake(self, grasp: Grasp) -> None:
        for position, steps in procedure.lift_and_shake_path(np.array(self._palm_position(grasp, self._depth))):
            self._place_palm(position)
            self._step(steps)

    def _is_held(self, rest_z: float) -> bool:
        position, R = self._object_state()
        return procedure.is_held(position[2], rest_z, R, self._touching_links())

    def _release(self) -> None:
        """Open the hand, take it away, let the object come to rest."""
        for j in self._flex:
            self._targets[j] = 0.0
        self._step(SETTLE_STEPS)
        self._place_palm(AWAY, teleport=True)
        self._step(SETTLE_STEPS, trace=False)

    def execute(self, grasp: Grasp, object_pose: Pose2D, trace_every: int = 0, allow_miss: bool = False) -> GraspResult:
        """Run one grasp attempt on the object placed at ``object_pose`` (world frame), as
        ``GraspWorld.execute`` does."""
        if self.model is None:
            raise RuntimeError("this MuJoCoWorld is closed; create a new one (or use it as a `with` block) to execute grasps")
        x, y, theta = self.check_object_pose(object_pose)
        self.check_grasp(grasp, (x, y, theta), reach=not allow_miss)
        self._trace_every, self._trajectory = procedure.check_trace_every(trace_every), []
        self._reset(x, y, theta, grasp)
        if self._near(self._object_geoms, 0.0):
            # The pre-grasp pose overlaps the object: keep the hand out of the way while it settles.
            self._place_palm([x, y, PARK_HEIGHT], teleport=True)
        self._step(SETTLE_STEPS)
        rest_z = float(self._object_state()[0][2])

        self._depth, approach_stop = self._approach(grasp)
        self._close_fingers()
        joint_angles = self._joint_positions()
        if self.joint_noise_std > 0:
            joint_angles = joint_angles + self._rng.normal(0.0, self.joint_noise_std, size=joint_angles.shape)
        contacts = self._contacts()
        pads = [name in contacts["links"] for name in hand.PAD_LINKS]
        palm_pose = self._palm_pose()

        epsilon, stable = 0.0, False
        if any(pads):
            q = self._joint_positions()
            self._targets.update({j: min(limit, qj + SQUEEZE_DELTA) for j, qj, limit in zip(self._flex, q, procedure.FLEX_LIMITS)})
            self._set_torques(1.0)
            self._step(SQUEEZE_STEPS)
            epsilon = self._epsilon()
            self._lift_and_shake(grasp)
            stable = self._is_held(rest_z)
            if not stable:
                self._release()
        pose_after, upright = self._object_pose2d()
        return GraspResult(
            object=self.spec.name,
            grasp=grasp.to_dict(),
            object_pose=[x, y, theta],
            joint_angles=[float(v) for v in joint_angles],
            pad_contacts=pads,
            contacts=contacts,
            epsilon=float(epsilon),
            stable=stable,
            object_pose_after=pose_after,
            object_upright_after=upright,
            approach_depth=float(self._depth),
            palm_pose=palm_pose,
            num_steps=self._steps,
            approach_stop=approach_stop,
            trajectory=self._trajectory,
        )
