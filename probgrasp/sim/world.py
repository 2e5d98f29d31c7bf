"""The grasp world: one PyBullet client with a table, the hand and one object.

An attempt (``GraspWorld.execute``; its world-independent parts and constants are in
``probgrasp.sim.procedure``), all at ``DT = 1/240`` s:

1. reset the simulation; put the object at ``object_pose`` on the table and let it settle;
2. put the hand at a pre-grasp pose ``PREGRASP_DISTANCE`` behind the grasp centre, fingers open
   at the grasp's spread; the free-space part of the approach is swept kinematically
   (collision queries, no dynamics: nothing can touch there), the last ``GUARD_DISTANCE`` runs
   in dynamics at ``APPROACH_SPEED`` until any hand link touches the object or the table, or
   the grasp centre reaches the grasp point (guarded approach);
3. close each finger (guarded and gentle): the distal joint follows the proximal at the BH8
   coupling ratio until the proximal link is stopped by contact, then closes alone; a link is
   stopped by a contact or a stall, a finger by its distal link or its limits. Closing torques
   are ``CLOSING_TORQUE_FRACTION`` of the joints' limits so that a touch barely moves the object;
4. read the sensor readings Z: the six flexion angles, which of the seven pads touch, and the
   contacts (points, inward normals, normal forces);
5. squeeze with full torque for ``SQUEEZE_STEPS`` and compute the Ferrari-Canny epsilon of the
   contacts then (palm included);
6. lift ``LIFT_HEIGHT`` and shake vertically (``SHAKE_AMPLITUDE`` at ``SHAKE_FREQUENCY`` for
   ``SHAKE_CYCLES`` cycles, peak acceleration about 0.5 g);
7. ``stable``: after the shake the object is still lifted (within ``STABLE_DROP`` of the lift),
   touched by at least two fingers, and tilted less than ``STABLE_MAX_TILT`` (an object hooked
   by its edge tilts);
8. report the object's pose after the attempt: in the hand when stable, otherwise where it came
   to rest after the hand opened and was taken away.

A grasp whose closed fingers touch nothing skips steps 5-7 (nothing can be lifted): epsilon 0,
not stable.
"""

from __future__ import annotations

import math

import numpy as np

from probgrasp import checks
from probgrasp.pose import Grasp, Pose2D
from probgrasp.sim import hand, procedure
from probgrasp.sim.bullet import pybullet as p
from probgrasp.sim.objects import DATA_PATH, TABLE_HALF_EXTENT, ObjectSpec, base_offset_z, get_object, load_object
from probgrasp.sim.procedure import (
    APPROACH_SPEED, CLOSING_TORQUE_FRACTION, DT, FINGER_FRICTION, GUARD_DISTANCE, MAX_CLOSE_STEPS, MAX_JOINT_NOISE_STD, PARK_HEIGHT,
    SETTLE_STEPS, SQUEEZE_DELTA, SQUEEZE_STEPS, STABLE_MAX_TILT, SWEEP_STEP, TABLE_BACKOFF, TABLE_FRICTION, FingerCloser, hand_rotation,
    quat_from_matrix, tilt)
from probgrasp.sim.result import PREGRASP_DISTANCE, GraspResult

BASE_MAX_FORCE = 400.0  # N, the constraint that carries the palm (the "arm")


class GraspWorld:
    """A PyBullet world (its own ``p.DIRECT`` client) in which grasps are executed; the default
    ``probgrasp.sim.protocol.World``.

    >>> world = GraspWorld("box", seed=0)
    >>> result = world.execute(Grasp(0.0, 0.0, 0.0), Pose2D(0.0, 0.0, 0.0))  # doctest: +SKIP

    ``seed`` (an int in ``[0, 2**32 - 1]``) seeds the joint-encoder noise (``joint_noise_std``
    radians, in ``[0, MAX_JOINT_NOISE_STD]``, 0 by default: Bullet is deterministic, so the same
    seed and inputs give an identical ``GraspResult``).
    """

    kind = "pybullet"  # its world spec (``probgrasp.sim.worlds``): the world models learned in it name

    def __init__(self, object: str = "box", seed: int = 0, joint_noise_std: float = 0.0):
        self.spec: ObjectSpec = get_object(object)
        self.seed = checks.seed(seed)
        self.joint_noise_std = checks.real(joint_noise_std, "joint_noise_std", 0.0, MAX_JOINT_NOISE_STD)
        self._rng = np.random.default_rng(self.seed)
        self.client = p.connect(p.DIRECT)
        self._joint_index = {}
        self._link_index = {}
        self._trace_every, self._trajectory = 0, []

    @property
    def object_name(self) -> str:
        return self.spec.name

    # -- lifetime ----------------------------------------------------------------------------
    def close(self) -> None:
        if self.client is not None and p.isConnected(self.client):
            p.disconnect(self.client)
        self.client = None

    def __enter__(self) -> "GraspWorld":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

    # -- input checks ------------------------------------------------------------------------
    def check_object_pose(self, object_pose) -> tuple[float, float, float]:
        """``(x, y, theta)`` floats of one pose (``Pose2D``, sequence or tensor); NaN, inf,
        batched or off-table poses raise."""
        return procedure.check_object_pose(self.spec, object_pose)

    def check_grasp(self, grasp: Grasp, object_pose: tuple[float, float, float], reach: bool = True) -> None:
        """Refuse a grasp the hand cannot carry out on this object (``procedure.check_grasp``):
        its grasp point off the table, or (``reach``) the object beyond the hand's reach."""
        procedure.check_grasp(self.spec, grasp, object_pose, reach)

    # -- the scene ---------------------------------------------------------------------------
    def _build_scene(self, x: float, y: float, theta: float, grasp: Grasp) -> None:
        c = self.client
        p.resetSimulation(physicsClientId=c)
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        p.setTimeStep(DT, physicsClientId=c)
        p.setAdditionalSearchPath(DATA_PATH, physicsClientId=c)
        half = [TABLE_HALF_EXTENT, TABLE_HALF_EXTENT, 0.025]
        table_shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
        table_visual = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=[0.6, 0.5, 0.4, 1], physicsClientId=c)
        self.table = p.createMultiBody(0, table_shape, table_visual, basePosition=[0, 0, -0.025], physicsClientId=c)
        p.changeDynamics(self.table, -1, lateralFriction=TABLE_FRICTION, physicsClientId=c)

        orientation = p.getQuaternionFromEuler([0, 0, theta])
        self.object = load_object(c, self.spec, [x, y, base_offset_z(self.spec) + 1e-4], orientation)

        self.R_palm = hand_rotation(grasp)
        self.hand = p.loadURDF(str(hand.HAND_URDF), self._palm_position(grasp, 0.0), quat_from_matrix(self.R_palm),
                               flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=c)
        if not self._joint_index:
            for j in range(p.getNumJoints(self.hand, physicsClientId=c)):
                info = p.getJointInfo(self.hand, j, physicsClientId=c)
                self._joint_index[info[1].decode()] = j
                self._link_index[info[12].decode()] = j
            self._link_index["palm"] = -1
        for j in range(p.getNumJoints(self.hand, physicsClientId=c)):
            p.changeDynamics(self.hand, j, lateralFriction=FINGER_FRICTION, physicsClientId=c)
        p.changeDynamics(self.hand, -1, lateralFriction=FINGER_FRICTION, physicsClientId=c)
        self.base_constraint = p.createConstraint(self.hand, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, 0],
                                                  self._palm_position(grasp, 0.0), childFrameOrientation=quat_from_matrix(self.R_palm),
                                                  physicsClientId=c)
        self._orientation = quat_from_matrix(self.R_palm)
        self._flex = [self._joint_index[n] for n in hand.FLEX_JOINTS]
        self._spread = [self._joint_index[n] for n in hand.SPREAD_JOINTS]
        for j in self._spread:
            p.resetJointState(self.hand, j, grasp.spread, physicsClientId=c)
        self._targets = {j: 0.0 for j in self._flex} | {j: grasp.spread for j in self._spread}
        self._torque = {j: self._max_torque(j) * CLOSING_TORQUE_FRACTION for j in self._flex} | {j: hand.SPREAD_TORQUE for j in self._spread}
        self._steps = 0

    def _max_torque(self, joint: int) -> float:
        return p.getJointInfo(self.hand, joint, physicsClientId=self.client)[10]

    def _palm_position(self, grasp: Grasp, depth: float) -> list[float]:
        return procedure.palm_position(self.spec, grasp, self.R_palm, depth)

    def _move_base(self, position) -> None:
        p.changeConstraint(self.base_constraint, jointChildPivot=list(position), jointChildFrameOrientation=self._orientation,
                           maxForce=BASE_MAX_FORCE, physicsClientId=self.client)

    def _step(self, n: int = 1) -> None:
        joints = list(self._targets)
        for _ in range(n):
            p.setJointMotorControlArray(self.hand, joints, p.POSITION_CONTROL, targetPositions=[self._targets[j] for j in joints],
                                        forces=[self._torque[j] for j in joints], physicsClientId=self.client)
            p.stepSimulation(physicsClientId=self.client)
            self._steps += 1
            if self._trace_every and self._steps % self._trace_every == 0:
                self._trajectory.append(self._frame())

    def _frame(self) -> dict:
        """The scene now: the object frame's pose (origin on its base, under its centre), the
        palm's pose and the flexion angles."""
        c = self.client
        position, R = self._object_state()
        origin = position - R[:, 2] * base_offset_z(self.spec)
        orientation = p.getBasePositionAndOrientation(self.object, physicsClientId=c)[1]
        palm = p.getBasePositionAndOrientation(self.hand, physicsClientId=c)
        return {"t": self._steps * DT, "object": [float(v) for v in (*origin, *orientation)], "palm": [float(v) for v in (*palm[0], *palm[1])],
                "joints": [float(v) for v in self._joint_positions(self._flex)]}

    def _touching_links(self) -> set[int]:
        return {c[3] for c in p.getContactPoints(self.hand, self.object, physicsClientId=self.client)}

    def _joint_positions(self, joints) -> np.ndarray:
        return np.array([s[0] for s in p.getJointStates(self.hand, joints, physicsClientId=self.client)])

    def _object_state(self) -> tuple[np.ndarray, np.ndarray]:
        position, orientation = p.getBasePositionAndOrientation(self.object, physicsClientId=self.client)
        return np.array(position), np.array(p.getMatrixFromQuaternion(orientation)).reshape(3, 3)

    def _object_pose2d(self) -> tuple[list[float], bool]:
        """Planar pose ``[x, y, theta]`` of the object and whether it stands upright."""
        position, R = self._object_state()
        return [float(position[0]), float(position[1]), math.atan2(R[1, 0], R[0, 0])], tilt(R) < STABLE_MAX_TILT

    # -- the attempt -------------------------------------------------------------------------
    def _approach(self, grasp: Grasp) -> tuple[float, str]:
        """Guarded approach; returns the depth reached (metres from the pre-grasp point) and why
        it stopped (``"object"``, ``"table"`` or ``"reached"``)."""
        c = self.client
        full = PREGRASP_DISTANCE
        # Kinematic sweep: the first depth (5 mm steps, then bisection to 1 mm) at which the hand
        # comes within the guard distance of the object or touches the table.

        def clear(depth: float) -> bool:
            p.resetBasePositionAndOrientation(self.hand, self._palm_position(grasp, depth), self._orientation, physicsClientId=c)
            return not (p.getClosestPoints(self.hand, self.object, GUARD_DISTANCE, physicsClientId=c)
                        or p.getClosestPoints(self.hand, self.table, 0.0, physicsClientId=c))

        start = 0.0
        while not clear(start):
            # A hand moving in to the pre-grasp pose would have touched the object on the way:
            # start the guarded approach further back; it then stops on the object at once (a
            # reading like any other: a shortfall beyond PREGRASP_DISTANCE), not an error.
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
        p.resetBasePositionAndOrientation(self.hand, self._palm_position(grasp, depth), self._orientation, physicsClientId=c)
        self._move_base(self._palm_position(grasp, depth))
        # Dynamic, guarded stretch.
        step = APPROACH_SPEED * DT
        while depth < full:
            depth = min(full, depth + step)
            self._move_base(self._palm_position(grasp, depth))
            self._step()
            if self._touching_links():
                return depth, "object"
            if p.getContactPoints(self.hand, self.table, physicsClientId=c):
                # Fingertips on the table cannot close: back off before closing.
                depth -= TABLE_BACKOFF
                self._move_base(self._palm_position(grasp, depth))
                self._step(SETTLE_STEPS // 2)
                return depth, "table"
        return depth, "reached"

    def _close_fingers(self) -> None:
        """Guarded closing with the BH8 coupling (``procedure.FingerCloser``); a joint's child
        link has the joint's index, so the touching links name the joints to stop."""
        closer = FingerCloser((self._joint_index[f"{f}_j1"], self._joint_index[f"{f}_j2"]) for f in hand.FINGERS)
        for _ in range(MAX_CLOSE_STEPS):
            touching = self._touching_links()
            q = {j: v for j, v in zip(self._flex, self._joint_positions(self._flex))}
            if closer.update(q, touching, self._targets):
                break
            self._step()

    def _contacts(self) -> dict:
        """Contacts between hand and object: links, world points, inward normals, forces."""
        points = p.getContactPoints(self.hand, self.object, physicsClientId=self.client)
        return {
            "links": [self._link_name(q[3]) for q in points],
            "points": [list(q[6]) for q in points],
            "normals": [[-v for v in q[7]] for q in points],  # contactNormalOnB points out of the object
            "forces": [float(q[9]) for q in points],
        }

    def _link_name(self, link: int) -> str:
        return "palm" if link == -1 else p.getJointInfo(self.hand, link, physicsClientId=self.client)[12].decode()

    def _epsilon(self) -> float:
        """Ferrari-Canny epsilon of the current contacts, merged per link (Bullet reports up to
        four manifold points per link pair)."""
        centre, _ = self._object_state()
        centre = centre + np.array([0, 0, self.spec.height / 2 - base_offset_z(self.spec)])
        return procedure.contact_epsilon(self._contacts(), centre, self.spec)

    def _lift_and_shake(self, grasp: Grasp) -> None:
        for position, steps in procedure.lift_and_shake_path(np.array(self._palm_position(grasp, self._depth))):
            self._move_base(position)
            self._step(steps)

    def _is_held(self, rest_z: float) -> bool:
        position, R = self._object_state()
        return procedure.is_held(position[2], rest_z, R, (self._link_name(link) for link in self._touching_links()))

    def _release(self) -> None:
        """Open the hand and take it away (removed: teleporting it could fling the object),
        then let the object come to rest."""
        for j in self._flex:
            self._targets[j] = 0.0
        self._step(SETTLE_STEPS)
        p.removeBody(self.hand, physicsClientId=self.client)
        for _ in range(SETTLE_STEPS):
            p.stepSimulation(physicsClientId=self.client)
            self._steps += 1

    def execute(self, grasp: Grasp, object_pose: Pose2D, trace_every: int = 0, allow_miss: bool = False) -> GraspResult:
        """Run one grasp attempt on the object placed at ``object_pose`` (world frame);
        ``trace_every > 0`` keeps a frame of the scene every that many steps in
        ``result.trajectory`` (it does not change the physics). A grasp beyond the hand's reach of
        the object is refused (``check_grasp``) unless ``allow_miss``: then it is simulated, and
        misses, as a grasp planned from a belief far from the truth does."""
        if self.client is None:
            raise RuntimeError("this GraspWorld is closed; create a new one (or use it as a `with` block) to execute grasps")
        x, y, theta = self.check_object_pose(object_pose)
        self.check_grasp(grasp, (x, y, theta), reach=not allow_miss)
        self._trace_every, self._trajectory = procedure.check_trace_every(trace_every), []
        self._build_scene(x, y, theta, grasp)
        if p.getClosestPoints(self.hand, self.object, 0.0, physicsClientId=self.client):
            # The pre-grasp pose overlaps the object: keep the hand out of the way while the
            # object settles (the approach then starts further back, see _approach).
            parked = [x, y, PARK_HEIGHT]
            p.resetBasePositionAndOrientation(self.hand, parked, self._orientation, physicsClientId=self.client)
            self._move_base(parked)
        self._step(SETTLE_STEPS)
        rest_z = float(self._object_state()[0][2])

        self._depth, approach_stop = self._approach(grasp)
        self._close_fingers()
        joint_angles = self._joint_positions(self._flex)
        if self.joint_noise_std > 0:
            joint_angles = joint_angles + self._rng.normal(0.0, self.joint_noise_std, size=joint_angles.shape)
        contacts = self._contacts()
        pads = [name in contacts["links"] for name in hand.PAD_LINKS]
        palm_position, palm_orientation = p.getBasePositionAndOrientation(self.hand, physicsClientId=self.client)

        epsilon, stable = 0.0, False
        if any(pads):
            # Squeeze: full torque, but aim only SQUEEZE_DELTA beyond where each joint stopped, so
            # a finger that slips off does not swing through and fling the object.
            q = self._joint_positions(self._flex)
            self._targets.update({j: min(limit, qj + SQUEEZE_DELTA) for j, qj, limit in zip(self._flex, q, procedure.FLEX_LIMITS)})
            self._torque.update({j: self._max_torque(j) for j in self._flex})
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
            palm_pose=[float(v) for v in (*palm_position, *palm_orientation)],
            num_steps=self._steps,
            approach_stop=approach_stop,
            trajectory=self._trajectory,
        )
