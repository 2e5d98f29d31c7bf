"""The grasp attempt every simulated world carries out, apart from the simulator: its timings and
gains, where the hand goes along the approach, which calls are refused, the closing controller
with the BH8 coupling, and the epsilon of an attempt's contacts.

``probgrasp.sim.world`` (PyBullet) and ``probgrasp.sim.mujoco_world`` (MuJoCo) call these with
their own simulator's state, so that both make the same attempt (``GraspWorld``'s docstring
describes it step by step).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from probgrasp import quality
from probgrasp.pose import Grasp, as_pose2d
from probgrasp.sim import hand
from probgrasp.sim.objects import TABLE_HALF_EXTENT, ObjectSpec
from probgrasp.sim.result import PREGRASP_DISTANCE

DT = 1.0 / 240.0
TABLE_FRICTION = 0.5
FINGER_FRICTION = 1.0  # rubber pads; a contact's friction is the product of the two bodies' coefficients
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
# Encoder noise beyond a few degrees is not a sensor.
MAX_JOINT_NOISE_STD = 0.1  # rad
PARK_HEIGHT = 2.0  # m: where the hand waits while the object settles, if its pre-grasp pose overlaps it
# An upper bound on how far from its grasp centre the hand can touch anything (metres): from the
# grasp centre to a knuckle, plus a whole open finger, plus a pad's thickness.
HAND_REACH = (math.hypot(hand.KNUCKLE_X, hand.SPREAD_Y, hand.PALM_SIZE[2] / 2 + hand.KNUCKLE_HEIGHT - hand.GRASP_CENTRE_Z)
              + hand.PROXIMAL_SIZE[2] + hand.DISTAL_SIZE[2] + hand.PROXIMAL_SIZE[0])
FLEX_LIMITS = (hand.PROXIMAL_LIMIT, hand.DISTAL_LIMIT) * len(hand.FINGERS)  # hand.FLEX_JOINTS order


def quat_from_matrix(R: np.ndarray) -> list[float]:
    """xyzw quaternion (PyBullet's order) of a rotation matrix, through scipy: a conversion by
    hand loses the relative signs when the scalar part is 0 (every top grasp's half turn)."""
    return [float(v) for v in Rotation.from_matrix(R).as_quat()]


def tilt(R: np.ndarray) -> float:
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


def grasp_point(spec: ObjectSpec, grasp: Grasp) -> np.ndarray:
    """Where the grasp centre should end up ``(3,)``: at the object's grasp height for a side
    grasp, ``TOP_GRASP_DEPTH`` below its top for a top grasp."""
    if grasp.approach == "side":
        return np.array([grasp.x, grasp.y, spec.grasp_height])
    return np.array([grasp.x, grasp.y, spec.height - TOP_GRASP_DEPTH])


def palm_position(spec: ObjectSpec, grasp: Grasp, R_palm: np.ndarray, depth: float) -> list[float]:
    """Palm origin with the grasp centre ``depth`` metres along the approach from the
    pre-grasp point (``depth = PREGRASP_DISTANCE`` puts it on the grasp point)."""
    approach = R_palm[:, 2]
    centre = grasp_point(spec, grasp) + approach * (depth - PREGRASP_DISTANCE)
    return list(centre - R_palm @ np.array([0.0, 0.0, hand.GRASP_CENTRE_Z]))


def check_object_pose(spec: ObjectSpec, object_pose) -> tuple[float, float, float]:
    """``(x, y, theta)`` floats of one pose (``Pose2D``, sequence or tensor); NaN, inf,
    batched or off-table poses raise."""
    x, y, theta = as_pose2d(object_pose, "object_pose").tolist()
    limit = TABLE_HALF_EXTENT - spec.footprint_radius
    if abs(x) > limit or abs(y) > limit:
        raise ValueError(f"object pose ({x:.3f}, {y:.3f}) is off the table: |x| and |y| must be <= {limit:.3f} m "
                         f"for the {spec.name}")
    return x, y, theta


def check_grasp(spec: ObjectSpec, grasp: Grasp, object_pose: tuple[float, float, float], reach: bool = True) -> None:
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
    limit = HAND_REACH + spec.footprint_radius
    if reach and distance > limit:
        raise ValueError(f"grasp {grasp} cannot reach the {spec.name} at ({centre[0]:.3f}, {centre[1]:.3f}): its approach "
                         f"passes {distance:.3f} m from the object, beyond the hand's reach of {limit:.3f} m (an episode, "
                         f"whose planner does not know the pose, executes it as a miss: execute(..., allow_miss=True))")


def check_trace_every(trace_every) -> int:
    if isinstance(trace_every, bool) or not isinstance(trace_every, int) or trace_every < 0:
        raise ValueError(f"trace_every must be an int >= 0, got {trace_every!r}")
    return trace_every


class FingerCloser:
    """Guarded closing with the BH8 coupling, one motor per finger, one control step at a time.

    ``fingers`` are ``(proximal, distal)`` joint keys, whatever the world indexes its joints by;
    each finger goes ``coupled`` (the distal joint follows the proximal at ``DISTAL_COUPLING``)
    -> ``distal`` (the proximal link is stopped, the distal closes alone: the TorqueSwitch) ->
    ``stopped``. A link is stopped by a contact or a stall, a finger by its distal link or its
    limits. The world calls ``update`` before each step with the joint positions and the joints
    whose child link touches the object; it moves ``targets`` (joint key -> position target).
    """

    def __init__(self, fingers):
        self.fingers = [tuple(f) for f in fingers]
        self.joints = [j for f in self.fingers for j in f]
        self.state = {f: "coupled" for f in self.fingers}
        self.history: list[dict] = []

    @property
    def done(self) -> bool:
        return all(s == "stopped" for s in self.state.values())

    def update(self, q: dict, touching, targets: dict) -> bool:
        """One control step: ``q`` joint key -> position, ``touching`` the keys of joints whose
        child link touches the object; returns whether every finger has stopped."""
        dq = CLOSE_RATE * DT
        self.history.append(q)
        stalled = {}
        if len(self.history) > STALL_WINDOW:
            old = self.history[-STALL_WINDOW - 1]
            stalled = {j: abs(q[j] - old[j]) < STALL_TOLERANCE for j in self.joints}
        for finger in self.fingers:
            j1, j2 = finger
            if self.state[finger] == "coupled":
                if j2 in touching or stalled.get(j2, False):
                    self.state[finger] = "stopped"
                elif j1 in touching or stalled.get(j1, False) or targets[j1] >= hand.PROXIMAL_LIMIT:
                    self.state[finger] = "distal"
                else:
                    targets[j1] = min(hand.PROXIMAL_LIMIT, targets[j1] + dq)
                    targets[j2] = min(hand.DISTAL_LIMIT, hand.DISTAL_COUPLING * targets[j1])
            if self.state[finger] == "distal":
                targets[j1] = min(targets[j1], q[j1] + 0.01)  # hold where it was stopped
                if j2 in touching or stalled.get(j2, False) or targets[j2] >= hand.DISTAL_LIMIT:
                    self.state[finger] = "stopped"
                else:
                    targets[j2] = min(hand.DISTAL_LIMIT, targets[j2] + dq)
            if self.state[finger] == "stopped":
                # Hold gently where the links are (targets a little inside keep the touch).
                targets[j1] = min(targets[j1], q[j1] + 0.01)
                targets[j2] = min(targets[j2], q[j2] + 0.01)
        return self.done


def lift_and_shake_path(base: np.ndarray) -> list[tuple[np.ndarray, int]]:
    """The palm's positions after the squeeze, each with the steps to run there: up
    ``LIFT_HEIGHT`` at ``LIFT_SPEED`` from ``base (3,)``, a vertical shake of ``SHAKE_CYCLES``
    cycles, then ``HOLD_STEPS`` at the top."""
    path = []
    lift_steps = int(round(LIFT_HEIGHT / (LIFT_SPEED * DT)))
    for k in range(1, lift_steps + 1):
        path.append((base + np.array([0, 0, LIFT_HEIGHT * k / lift_steps]), 1))
    top = base + np.array([0, 0, LIFT_HEIGHT])
    shake_steps = int(round(SHAKE_CYCLES / (SHAKE_FREQUENCY * DT)))
    for k in range(1, shake_steps + 1):
        path.append((top + np.array([0, 0, SHAKE_AMPLITUDE * math.sin(2 * math.pi * SHAKE_FREQUENCY * k * DT)]), 1))
    path.append((top, HOLD_STEPS))
    return path


def is_held(height: float, rest_z: float, R: np.ndarray, touching_links) -> bool:
    """The shake test's verdict: the object still lifted (within ``STABLE_DROP`` of the lift from
    its rest height ``rest_z``), tilted less than ``STABLE_MAX_TILT`` (rotation ``R (3, 3)``) and
    touched by at least two fingers (``touching_links``: hand link names)."""
    fingers = {link.split("_")[0] for link in touching_links} - {"palm"}
    return bool(height - rest_z > LIFT_HEIGHT - STABLE_DROP and tilt(R) < STABLE_MAX_TILT and len(fingers) >= 2)


def contact_epsilon(contacts: dict, centre: np.ndarray, spec: ObjectSpec) -> float:
    """Ferrari-Canny epsilon of an attempt's contacts (``GraspResult.contacts``: links, world
    points, inward normals, normal forces), merged per link about the object's centre ``(3,)``.

    A simulator reports several points per touching pair (Bullet up to four); each link's are
    merged into one (force-weighted centroid, mean normal), so a finger counts once.
    """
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
    return quality.epsilon(np.array(merged_points), np.array(merged_normals), FINGER_FRICTION * spec.friction,
                           center=centre, char_length=spec.char_length)
