"""What one attempt in the simulator produced (``GraspResult``), checked field by field when read
back from JSON."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields

import numpy as np

from probgrasp.pose import Grasp
from probgrasp.sim import hand

PREGRASP_DISTANCE = 0.30  # the approach starts with the grasp centre this far behind the grasp point
APPROACH_STOPS = ("object", "table", "reached")  # GraspResult.approach_stop


@dataclass
class GraspResult:
    """What one attempt produced; round-trips through JSON (``to_json`` / ``from_json``).

    ``joint_angles``: the six flexion angles (``hand.FLEX_JOINTS`` order) where the fingers
    stopped; ``pad_contacts``: seven booleans (``hand.PAD_LINKS`` order); ``contacts``:
    ``{"links", "points", "normals", "forces"}`` at that moment, points in the world frame,
    normals into the object, normal forces in newtons. ``epsilon`` and ``stable`` describe the
    squeezed and shaken grasp; ``object_pose_after`` is ``[x, y, theta]``; ``palm_pose`` the
    palm's world position and xyzw quaternion when the readings were taken.
    """

    object: str
    grasp: dict
    object_pose: list[float]
    joint_angles: list[float]
    pad_contacts: list[bool]
    contacts: dict
    epsilon: float
    stable: bool
    object_pose_after: list[float]
    object_upright_after: bool
    approach_depth: float  # how far the grasp centre got along the approach, metres
    palm_pose: list[float]  # palm position and xyzw quaternion (world) when the readings were taken
    num_steps: int
    # Why the guarded approach ended: "object" (a hand link touched it), "table" (backed off the
    # table) or "reached" (the grasp centre got to the grasp point untouched).
    approach_stop: str = "reached"
    # With execute(..., trace_every=k): every k steps {"t": s, "object": [x,y,z,qx,qy,qz,qw],
    # "palm": [...], "joints": [6 flexion angles]} (for recordings on a sim_time timeline).
    trajectory: list = field(default_factory=list)

    @property
    def touched(self) -> bool:
        return any(self.pad_contacts)

    @property
    def approach_shortfall(self) -> float:
        """How far short of the grasp point the guarded approach stopped, metres (0: reached)."""
        return PREGRASP_DISTANCE - self.approach_depth

    def to_dict(self) -> dict:
        return asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict())

    @classmethod
    def from_dict(cls, data: dict) -> "GraspResult":
        """Parse ``to_dict``'s output, checking every field's type, length and range (a
        ``"False"`` string or ``1.5`` is not a boolean); raises ``ValueError``/``TypeError``
        naming the field."""
        if not isinstance(data, dict):
            raise TypeError(f"a GraspResult dict must be a dict, got {type(data).__name__}")
        names = [f.name for f in fields(cls)]
        optional = ("approach_stop", "trajectory")  # have defaults: older results lack them
        missing = [n for n in names if n not in data and n not in optional]
        unknown = sorted(str(k) for k in data if k not in names)
        if missing or unknown:
            raise ValueError(f"GraspResult fields missing: {missing}, unknown: {unknown}")
        if not isinstance(data["object"], str):
            raise TypeError(f"GraspResult.object must be a string, got {data['object']!r}")
        contacts = data["contacts"]
        keys = ("links", "points", "normals", "forces")
        if not isinstance(contacts, dict) or sorted(contacts) != sorted(keys):
            raise ValueError(f"GraspResult.contacts must be a dict with keys {', '.join(keys)}, got {contacts!r}")
        count = len(contacts["links"]) if isinstance(contacts["links"], list) else -1
        if count < 0 or not all(isinstance(v, str) for v in contacts["links"]):
            raise TypeError(f"GraspResult.contacts['links'] must be a list of link names, got {contacts['links']!r}")
        for key in ("points", "normals"):
            if not isinstance(contacts[key], list) or len(contacts[key]) != count:
                raise ValueError(f"GraspResult.contacts[{key!r}] must be a list of {count} points, got {contacts[key]!r}")
            for item in contacts[key]:
                _numbers(item, f"GraspResult.contacts[{key!r}] entry", 3)
        forces = _numbers(contacts["forces"], "GraspResult.contacts['forces']", count)
        trajectory = data.get("trajectory", [])
        if not isinstance(trajectory, list):
            raise TypeError(f"GraspResult.trajectory must be a list, got {type(trajectory).__name__}")
        epsilon = _numbers([data["epsilon"]], "GraspResult.epsilon", 1)[0]
        if epsilon < 0:
            raise ValueError(f"GraspResult.epsilon must be >= 0, got {epsilon!r}")
        approach_stop = data.get("approach_stop", "reached")
        if approach_stop not in APPROACH_STOPS:
            raise ValueError(f"GraspResult.approach_stop must be one of {', '.join(APPROACH_STOPS)}, got {approach_stop!r}")
        num_steps = data["num_steps"]
        if isinstance(num_steps, bool) or not isinstance(num_steps, int) or num_steps < 0:
            raise ValueError(f"GraspResult.num_steps must be an int >= 0, got {num_steps!r}")
        return cls(
            object=data["object"],
            grasp=Grasp.from_dict(data["grasp"]).to_dict(),
            object_pose=_numbers(data["object_pose"], "GraspResult.object_pose", 3),
            joint_angles=_numbers(data["joint_angles"], "GraspResult.joint_angles", len(hand.FLEX_JOINTS)),
            pad_contacts=[_boolean(v, "GraspResult.pad_contacts entry") for v in _sized(data["pad_contacts"], "GraspResult.pad_contacts", len(hand.PAD_LINKS))],
            contacts={"links": list(contacts["links"]), "points": [[float(v) for v in pt] for pt in contacts["points"]],
                      "normals": [[float(v) for v in n] for n in contacts["normals"]], "forces": forces},
            epsilon=epsilon,
            stable=_boolean(data["stable"], "GraspResult.stable"),
            object_pose_after=_numbers(data["object_pose_after"], "GraspResult.object_pose_after", 3),
            object_upright_after=_boolean(data["object_upright_after"], "GraspResult.object_upright_after"),
            approach_depth=_numbers([data["approach_depth"]], "GraspResult.approach_depth", 1)[0],
            palm_pose=_numbers(data["palm_pose"], "GraspResult.palm_pose", 7),
            num_steps=num_steps,
            approach_stop=approach_stop,
            trajectory=trajectory,
        )

    @classmethod
    def from_json(cls, text: str | bytes) -> "GraspResult":
        if not isinstance(text, (str, bytes, bytearray)):
            raise TypeError(f"GraspResult.from_json takes a JSON string, got {type(text).__name__}")
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise ValueError(f"GraspResult.from_json: not valid JSON ({e})") from e
        return cls.from_dict(data)


def _sized(value, name: str, size: int) -> list:
    if not isinstance(value, (list, tuple)):
        raise TypeError(f"{name} must be a list of {size}, got {type(value).__name__}: {value!r}")
    if len(value) != size:
        raise ValueError(f"{name} must have {size} entries, got {len(value)}: {value!r}")
    return list(value)


def _numbers(value, name: str, size: int) -> list[float]:
    """``size`` finite real numbers (bools and strings refused)."""
    out = []
    for v in _sized(value, name, size):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise TypeError(f"{name} must hold real numbers, got {type(v).__name__}: {v!r}")
        if not math.isfinite(v):
            raise ValueError(f"{name} must be finite, got {v!r}")
        out.append(float(v))
    return out


def _boolean(value, name: str) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be true or false, got {type(value).__name__}: {value!r}")
    return bool(value)
