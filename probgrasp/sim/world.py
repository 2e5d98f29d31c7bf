"""The grasp world: one PyBullet client with a table, the hand and one object.

An attempt (``GraspWorld.execute``), all at ``DT = 1/240`` s:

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
import pybullet as p
from scipy.spatial.transform import Rotation

from probgrasp import checks, quality
from probgrasp.pose import Grasp, Pose2D, as_pose2d
from probgrasp.sim import hand
from probgrasp.sim.objects import DATA_PATH, TABLE_HALF_EXTENT, ObjectSpec, base_offset_z, get_object, load_object
from probgrasp.sim.result import PREGRASP_DISTANCE, GraspResult

DT = 1.0 / 240.0
TABLE_FRICTION = 0.5
FINGER_FRICTION = 1.0  # rubber pads; Bullet multiplies the two bodies' coefficients
GUARD_DISTANCE = 0.006  # the last stretch before first contact runs in dynamics
SWEEP_STEP = 0.005  # resolution of the kinematic free-space sweep
APPROACH_SPEED = 0.15  # m/s in the guarded stretch
TOP_GRASP_DEPTH = 0.035  # a top grasp's centre sits this far below the object's top
TABLE_BACKOFF = 0.01  # retreat after a guarded stop on the table
CLOSE_RATE = 2.5  # rad/s of the finger motor while closing
CLOSING_TORQUE_FRACTION = 0.25
STALL_WINDOW = 12  # steps
STALL_TOLERANCE = 0.01  # rad moved over the window counts as stalled
MAX_CLOSE_STEPS = 240
SQUEEZE_STEPS = 40
SQUEEZE_DELTA = 0.15  # rad
LIFT_HEIGHT = 0.10
LIFT_SPEED = 0.3  # m/s
SHAKE_AMPLITUDE = 0.02  # m, vertical
SHAKE_FREQUENCY = 2.5  # Hz
SHAKE_CYCLES = 2
HOLD_STEPS = 24
STABLE_DROP = 0.03
STABLE_MAX_TILT = math.radians(30.0)
SETTLE_STEPS = 24
BASE_MAX_FORCE = 400.0  # N, the constraint that carries the palm (the "arm")
# Encoder noise beyond a few degrees is not a sensor.
MAX_JOINT_NOISE_STD = 0.1  # rad
PARK_HEIGHT = 2.0  # m: where the hand waits while the object settles, if its pre-grasp pose overlaps it
# An upper bound on how far from its grasp centre the hand can touch anything (metres): from the
# grasp centre to a knuckle, plus a whole open finger, plus a pad's thickness.
HAND_REACH = (math.hypot(hand.KNUCKLE_X, hand.SPREAD_Y, hand.PALM_SIZE[2] / 2 + hand.KNUCKLE_HEIGHT - hand.GRASP_CENTRE_Z)
              + hand.PROXIMAL_SIZE[2] + hand.DISTAL_SIZE[2] + hand.PROXIMAL_SIZE[0])


def _quat_from_matrix(R: np.ndarray) -> list[float]:
    """xyzw quaternion (PyBullet's order) of a rotation matrix, through scipy: a conversion by
    hand loses the relative signs when the scalar part is 0 (every top grasp's half turn)."""
    return [float(v) for v in Rotation.from_matrix(R).as_quat()]


def _tilt(R: np.ndarray) -> float:
    """Angle between a body's z axis (rotation ``R``, 3x3) and the world's vertical."""
    return math.acos(max(-1.0, min(1.0, R[2, 2])))


def hand_rotation(grasp: Grasp) -> np.ndarray:
    """``R_world_palm`` (3, 3): palm +z along the approach, +x from finger 3 to fingers 1-2.

    Side: z horizontal along ``psi``, y vertical (fingers 1 and 2 one above the other), so the
    fingers close horizontally. Top: z down, x horizontal at ``psi + pi/2``.
    """
    c, s = math.cos(grasp.psi), math.sin(grasp.psi)
    x = np.array([-s, c, 0.0])
    z = np.array([c, s, 0.0]) if grasp.approach == "side" else np.array([0.0, 0.0, -1.0])
    return np.column_stack([x, np.cross(z, x), z])


class GraspWorld:
    """A PyBullet world (its own ``p.DIRECT`` client) in which grasps are executed; the default
    ``probgrasp.sim.protocol.World``.

    >>> world = GraspWorld("box", seed=0)
    >>> result = world.execute(Grasp(0.0, 0.0, 0.0), Pose2D(0.0, 0.0, 0.0))  # doctest: +SKIP

    ``seed`` (an int in ``[0, 2**32 - 1]``) seeds the joint-encoder noise (``joint_noise_std``
    radians, in ``[0, MAX_JOINT_NOISE_STD]``, 0 by default: Bullet is deterministic, so the same
    seed and inputs give an identical ``GraspResult``).
    """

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
        x, y, theta = as_pose2d(object_pose, "object_pose").tolist()
        limit = TABLE_HALF_EXTENT - self.spec.footprint_radius
        if abs(x) > limit or abs(y) > limit:
            raise ValueError(f"object pose ({x:.3f}, {y:.3f}) is off the table: |x| and |y| must be <= {limit:.3f} m "
                             f"for the {self.spec.name}")
        return x, y, theta

    def check_grasp(self, grasp: Grasp, object_pose: tuple[float, float, float], reach: bool = True) -> None:
        """Refuse a grasp the hand cannot carry out on this object: its grasp point off the
        table, or (``reach``) the object beyond the hand's reach from anywhere on the approach
        (pre-grasp to grasp point for a side grasp, the grasp point itself for a top grasp).
        Aimed at a known pose, such a grasp would only ever miss."""
        if not isinstance(grasp, Grasp):
            raise TypeError(f"grasp must be a probgrasp.Grasp, got {type(grasp).__name__}: {grasp!r}")
        if abs(grasp.x) > TABLE_HALF_EXTENT or abs(grasp.y) > TABLE_HALF_EXTENT:
            raise ValueError(f"grasp point ({grasp.x:.3f}, {grasp.y:.3f}) is off the table (|x|, |y| <= {TABLE_HALF_EXTENT} m)")
        point = np.array([grasp.x, grasp.y])
        start = point
        if grasp.approach == "side":
            start = point - PREGRASP_DISTANCE * np.array([math.cos(grasp.psi), math.sin(grasp.psi)])
        segment = point - start
        centre = np.array(object_pose[:2])
        u = 0.0 if not segment.any() else float(np.clip((centre - start) @ segment / (segment @ segment), 0.0, 1.0))
        distance = float(np.linalg.norm(centre - (start + u * segment)))
        limit = HAND_REACH + self.spec.footprint_radius
        if reach and distance > limit:
            raise ValueError(f"grasp {grasp} cannot reach the {self.spec.name} at ({centre[0]:.3f}, {centre[1]:.3f}): its approach "
                             f"passes {distance:.3f} m from the object, beyond the hand's reach of {limit:.3f} m (an episode, "
                             f"whose planner does not know the pose, executes it as a miss: execute(..., allow_miss=True))")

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
        self.hand = p.loadURDF(str(hand.HAND_URDF), self._palm_position(grasp, 0.0), _quat_from_matrix(self.R_palm),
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
                                                  self._palm_position(grasp, 0.0), childFrameOrientation=_quat_from_matrix(self.R_palm),
                                                  physicsClientId=c)
        self._orientation = _quat_from_matrix(self.R_palm)
        self._flex = [self._joint_index[n] for n in hand.FLEX_JOINTS]
        self._spread = [self._joint_index[n] for n in hand.SPREAD_JOINTS]
        for j in self._spread:
            p.resetJointState(self.hand, j, grasp.spread, physicsClientId=c)
        self._targets = {j: 0.0 for j in self._flex} | {j: grasp.spread for j in self._spread}
        self._torque = {j: self._max_torque(j) * CLOSING_TORQUE_FRACTION for j in self._flex} | {j: hand.SPREAD_TORQUE for j in self._spread}
        self._steps = 0

    def _max_torque(self, joint: int) -> float:
        return p.getJointInfo(self.hand, joint, physicsClientId=self.client)[10]

    def _grasp_point(self, grasp: Grasp) -> np.ndarray:
        if grasp.approach == "side":
            return np.array([grasp.x, grasp.y, self.spec.grasp_height])
        return np.array([grasp.x, grasp.y, self.spec.height - TOP_GRASP_DEPTH])

    def _palm_position(self, grasp: Grasp, depth: float) -> list[float]:
        """Palm origin with the grasp centre ``depth`` metres along the approach from the
        pre-grasp point (``depth = PREGRASP_DISTANCE`` puts it on the grasp point)."""
        approach = self.R_palm[:, 2]
        centre = self._grasp_point(grasp) + approach * (depth - PREGRASP_DISTANCE)
        return list(centre - self.R_palm @ np.array([0.0, 0.0, hand.GRASP_CENTRE_Z]))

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
        return [float(position[0]), float(position[1]), math.atan2(R[1, 0], R[0, 0])], _tilt(R) < STABLE_MAX_TILT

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
        """Guarded closing with the BH8 coupling; one motor per finger."""
        dq = CLOSE_RATE * DT
        fingers = [(self._joint_index[f"{f}_j1"], self._joint_index[f"{f}_j2"]) for f in hand.FINGERS]
        state = {f: "coupled" for f in fingers}  # coupled -> distal -> stopped
        history = []
        links = {j: j for pair in fingers for j in pair}  # a joint's child link has the joint's index
        for _ in range(MAX_CLOSE_STEPS):
            touching = self._touching_links()
            q = {j: v for j, v in zip(self._flex, self._joint_positions(self._flex))}
            history.append(q)
            stalled = {}
            if len(history) > STALL_WINDOW:
                old = history[-STALL_WINDOW - 1]
                stalled = {j: abs(q[j] - old[j]) < STALL_TOLERANCE for j in self._flex}
            for finger in fingers:
                j1, j2 = finger
                if state[finger] == "coupled":
                    if links[j2] in touching or stalled.get(j2, False):
                        state[finger] = "stopped"
                    elif links[j1] in touching or stalled.get(j1, False) or self._targets[j1] >= hand.PROXIMAL_LIMIT:
                        state[finger] = "distal"
                    else:
                        self._targets[j1] = min(hand.PROXIMAL_LIMIT, self._targets[j1] + dq)
                        self._targets[j2] = min(hand.DISTAL_LIMIT, hand.DISTAL_COUPLING * self._targets[j1])
                if state[finger] == "distal":
                    self._targets[j1] = min(self._targets[j1], q[j1] + 0.01)  # hold where it was stopped
                    if links[j2] in touching or stalled.get(j2, False) or self._targets[j2] >= hand.DISTAL_LIMIT:
                        state[finger] = "stopped"
                    else:
                        self._targets[j2] = min(hand.DISTAL_LIMIT, self._targets[j2] + dq)
                if state[finger] == "stopped":
                    # Hold gently where the links are (targets a little inside keep the touch).
                    self._targets[j1] = min(self._targets[j1], q[j1] + 0.01)
                    self._targets[j2] = min(self._targets[j2], q[j2] + 0.01)
            if all(s == "stopped" for s in state.values()):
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
        """Ferrari-Canny epsilon of the current contacts, merged per link.

        Bullet reports up to four manifold points per link pair; each link's contact is merged
        into one point (force-weighted centroid, mean normal), so a finger counts once.
        """
        contacts = self._contacts()
        if not contacts["points"]:
            return 0.0
        links = np.array(contacts["links"])
        points, normals = np.array(contacts["points"]), np.array(contacts["normals"])
        forces = np.array(contacts["forces"]) + 1e-9
        merged_points, merged_normals = [], []
        for link in np.unique(links):
            mask = links == link
            w = forces[mask] / forces[mask].sum()
            merged_points.append(w @ points[mask])
            n = w @ normals[mask]
            merged_normals.append(n / max(np.linalg.norm(n), 1e-12))
        centre, _ = self._object_state()
        centre = centre + np.array([0, 0, self.spec.height / 2 - base_offset_z(self.spec)])
        return quality.epsilon(np.array(merged_points), np.array(merged_normals), FINGER_FRICTION * self.spec.friction,
                               center=centre, char_length=self.spec.char_length)

    def _lift_and_shake(self, grasp: Grasp) -> None:
        base = np.array(self._palm_position(grasp, self._depth))
        lift_steps = int(round(LIFT_HEIGHT / (LIFT_SPEED * DT)))
        for k in range(1, lift_steps + 1):
            self._move_base(base + np.array([0, 0, LIFT_HEIGHT * k / lift_steps]))
            self._step()
        top = base + np.array([0, 0, LIFT_HEIGHT])
        shake_steps = int(round(SHAKE_CYCLES / (SHAKE_FREQUENCY * DT)))
        for k in range(1, shake_steps + 1):
            dz = SHAKE_AMPLITUDE * math.sin(2 * math.pi * SHAKE_FREQUENCY * k * DT)
            self._move_base(top + np.array([0, 0, dz]))
            self._step()
        self._move_base(top)
        self._step(HOLD_STEPS)

    def _is_held(self, rest_z: float) -> bool:
        position, R = self._object_state()
        lifted = position[2] - rest_z > LIFT_HEIGHT - STABLE_DROP
        upright = _tilt(R) < STABLE_MAX_TILT
        fingers = {self._link_name(link).split("_")[0] for link in self._touching_links()} - {"palm"}
        return bool(lifted and upright and len(fingers) >= 2)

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
        if isinstance(trace_every, bool) or not isinstance(trace_every, int) or trace_every < 0:
            raise ValueError(f"trace_every must be an int >= 0, got {trace_every!r}")
        self._trace_every, self._trajectory = trace_every, []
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
            limits = [hand.PROXIMAL_LIMIT, hand.DISTAL_LIMIT] * len(hand.FINGERS)
            q = self._joint_positions(self._flex)
            self._targets.update({j: min(limit, qj + SQUEEZE_DELTA) for j, qj, limit in zip(self._flex, q, limits)})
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
