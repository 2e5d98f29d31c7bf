"""Episode recordings for the rerun viewer (the only part of probgrasp that imports rerun).

An ``EpisodeRecorder`` writes one episode to an ``.rrd`` file, never to a live viewer:

* static, once: the coordinate convention at ``world`` (right-handed, Z up), the table at
  ``world/table`` and the object's geometry at ``world/object/geometry`` (with a description of
  the object as ``AnyValues`` at ``world/object``);
* per attempt, on the sequence timeline ``attempt``: the true object pose (``Transform3D`` at
  ``world/object``, which carries the static geometry), the belief particles
  (``world/belief/particles``: ``Points3D`` coloured by weight, the weight itself riding along
  as the per-point ``AnyValues`` component ``weight``), the belief mean
  (``world/belief/mean``: a point and a heading arrow), the hand when a ``GraspResult`` is given
  (``world/hand/palm`` carries the palm's world pose, each finger link sits under it at
  ``world/hand/palm/<link>`` with its pose in the palm frame, and the contacts are arrows in the
  world frame at ``world/hand/contacts``) and scalars at ``plots/<key>``;
* within an attempt, on the duration timeline ``sim_time`` (``log_trajectory``): the object's
  full 3-D pose at ``world/sim/object`` and the moving hand at ``world/sim/hand``, from the
  frames ``GraspWorld.execute(..., trace_every=k)`` kept.

The file is written under a temporary name next to ``path`` and renamed on ``close``, so a
reader never sees a half-written recording under the final name.

``read_recording`` reads a file back into plain Python lists (for tests and tools); ``view``
opens it in the rerun viewer.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np
import rerun as rr

from probgrasp.io import check_output_dir
from probgrasp.sim import hand
from probgrasp.sim.objects import TABLE_HALF_EXTENT, ObjectSpec, get_object

ATTEMPT_TIMELINE = "attempt"
SIM_TIMELINE = "sim_time"
TABLE_THICKNESS = 0.02
PARTICLE_Z = 0.002  # particles are drawn just above the table
PARTICLE_RADIUS = 0.0025
MEAN_RADIUS = 0.006
HEADING_LENGTH = 0.06  # length of the belief mean's heading arrow
CONTACT_ARROW_PER_NEWTON = 0.005  # m per N
CONTACT_ARROW_MAX = 0.05  # m
FINGER_LINKS = tuple(name for name in hand.PAD_LINKS if name != "palm")

_TABLE_COLOR = (150, 120, 90, 255)
_MEAN_COLOR = (230, 40, 40, 255)
_PALM_COLOR = (77, 77, 77, 255)
_FINGER_COLOR = (217, 217, 230, 255)
_CONTACT_COLOR = (255, 60, 200, 255)


def _numpy(x, dtype=np.float64) -> np.ndarray:
    """A numpy copy of an array-like or a (possibly grad-carrying, possibly GPU) tensor."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=dtype)


def _weight_colors(weights: np.ndarray) -> np.ndarray:
    """``(N, 4)`` uint8 viridis colours of weights scaled by their maximum (the heaviest is yellow)."""
    from matplotlib import colormaps

    peak = weights.max() if weights.size else 0.0
    scaled = np.clip(weights / peak, 0.0, 1.0) if peak > 0 else np.zeros_like(weights)
    return (colormaps["viridis"](scaled) * 255).round().astype(np.uint8)


def _rr_quaternion(quaternion_xyzw) -> rr.Quaternion:
    """The one place where a quaternion enters rerun: PyBullet and rerun both order it xyzw."""
    return rr.Quaternion(xyzw=_numpy(quaternion_xyzw).tolist())


def _object_geometry(spec: ObjectSpec) -> list:
    """Archetypes drawing the object in its own frame (origin on the table under its centre)."""
    color = tuple(int(round(255 * c)) for c in spec.rgba)
    if spec.shape == "box":
        sx, sy, sz = spec.size
        return [rr.Boxes3D(half_sizes=[[sx / 2, sy / 2, sz / 2]], centers=[[0.0, 0.0, sz / 2]], colors=[color], fill_mode="solid")]
    # A cylinder, or a mesh drawn as its body cylinder (the mug: radius size[0], height size[2])
    # plus, where the bounding body reaches further along +y, a handle out to size[1].
    radius, reach, height = spec.size
    parts = [rr.Cylinders3D(lengths=[height], radii=[radius], centers=[[0.0, 0.0, height / 2]], colors=[color], fill_mode="solid")]
    if spec.shape == "mesh" and reach > radius:
        handle_half = [0.006, (reach - radius) / 2, 0.3 * height]
        parts.append(rr.Boxes3D(half_sizes=[handle_half], centers=[[0.0, (reach + radius) / 2, height / 2]], colors=[color], fill_mode="solid"))
    return parts


def _object_colors(names: list[str], weights: np.ndarray) -> np.ndarray:
    """``(N, 4)`` uint8: each particle in its object's colour (``ObjectSpec.rgba``), from a
    third of it for the lightest to all of it for the heaviest particle."""
    peak = weights.max() if weights.size else 0.0
    scaled = np.clip(weights / peak, 0.0, 1.0) if peak > 0 else np.zeros_like(weights)
    base = {n: np.asarray(get_object(n).rgba[:3], dtype=np.float64) for n in set(names)}
    rgb = np.stack([base[n] for n in names]) if names else np.zeros((0, 3))
    rgb = rgb * (1 / 3 + 2 / 3 * scaled[:, None])
    return np.column_stack([np.round(rgb * 255), np.full(len(names), 255)]).astype(np.uint8)


class EpisodeRecorder:
    """Writes one episode to an ``.rrd`` file (a file sink of its own ``RecordingStream``; no viewer).

    >>> with EpisodeRecorder(path, "box") as rec:  # doctest: +SKIP
    ...     rec.log_attempt(0, true_pose, particles, weights, belief_mean, result, {"entropy": 1.2})
    """

    def __init__(self, path, object_name: str, application_id: str = "probgrasp"):
        self.path = check_recording_path(path)
        self.spec = get_object(object_name)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._partial = self.path.with_name(f".{self.path.name}.{uuid.uuid4().hex[:8]}.partial")
        self._stream = rr.RecordingStream(application_id, recording_id=uuid.uuid4())
        if not rr.is_enabled(self._stream):
            raise RuntimeError("rerun logging is disabled (is the RERUN environment variable set to off?)")
        self._stream.save(self._partial)
        self._kinematics = None
        self._hand_shown = False
        self._sim_geometry_logged = False
        self._closed = False
        self._log_static()

    # --- static scene ---

    def _log_static(self) -> None:
        log = self._stream.log
        log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        log(
            "world/table",
            rr.Boxes3D(
                half_sizes=[[TABLE_HALF_EXTENT, TABLE_HALF_EXTENT, TABLE_THICKNESS / 2]],
                centers=[[0.0, 0.0, -TABLE_THICKNESS / 2]],
                colors=[_TABLE_COLOR],
                fill_mode="solid",
            ),
            static=True,
        )
        spec = self.spec
        log("world/object", rr.AnyValues(object=spec.name, shape=spec.shape, size=list(spec.size)), static=True)
        log("world/object/geometry", *_object_geometry(spec), static=True)

    # --- per attempt ---

    def log_attempt(self, attempt: int, true_pose, particles, weights, belief_mean, result=None, scalars: dict | None = None,
                    particle_objects=None, object_probs: dict | None = None) -> None:
        """Log attempt ``attempt`` (the ``attempt`` timeline's value).

        ``true_pose (3,)`` and ``belief_mean (3,)`` are ``[x, y, theta]``; ``particles (N, 3)``
        the same per particle with ``weights (N,)`` (normalised or not; colours scale by the
        largest); ``result`` a ``GraspResult`` (or anything with its fields) of the grasp made
        at this attempt; ``scalars`` a dict of numbers (``None`` skipped) logged at ``plots/<key>``.
        A belief over the object's identity: ``particle_objects`` the ``N`` particles' object
        names (the particles are then coloured by object, each in its object's colour darkened
        by weight, and carry ``object`` beside ``weight``) and ``object_probs`` ``{name: p}``,
        logged at ``plots/object_probs/<name>``.
        """
        self._check_open()
        self._stream.set_time(ATTEMPT_TIMELINE, sequence=int(attempt))
        log = self._stream.log

        x, y, theta = _numpy(true_pose)
        log("world/object", rr.Transform3D(translation=[x, y, 0.0], rotation=rr.RotationAxisAngle(axis=[0.0, 0.0, 1.0], radians=theta)))

        particles = _numpy(particles).reshape(-1, 3)
        weights = _numpy(weights).reshape(-1)
        if len(weights) != len(particles):
            raise ValueError(f"got {len(particles)} particles but {len(weights)} weights")
        positions = np.column_stack([particles[:, :2], np.full(len(particles), PARTICLE_Z)])
        if particle_objects is None:
            log(
                "world/belief/particles",
                rr.Points3D(positions, radii=PARTICLE_RADIUS, colors=_weight_colors(weights)),
                rr.AnyValues(weight=weights),
            )
        else:
            names = [str(n) for n in particle_objects]
            if len(names) != len(particles):
                raise ValueError(f"got {len(particles)} particles but {len(names)} particle_objects")
            log(
                "world/belief/particles",
                rr.Points3D(positions, radii=PARTICLE_RADIUS, colors=_object_colors(names, weights)),
                rr.AnyValues(weight=weights, object=names),
            )
        for name, p in (object_probs or {}).items():
            log(f"plots/object_probs/{name}", rr.Scalars(float(p)))

        mx, my, mtheta = _numpy(belief_mean)
        origin = [[mx, my, 2 * PARTICLE_Z]]
        log(
            "world/belief/mean",
            rr.Points3D(origin, radii=MEAN_RADIUS, colors=[_MEAN_COLOR]),
            rr.Arrows3D(origins=origin, vectors=[[HEADING_LENGTH * np.cos(mtheta), HEADING_LENGTH * np.sin(mtheta), 0.0]], colors=[_MEAN_COLOR]),
        )

        if result is not None:
            self._log_hand(result)
        elif self._hand_shown:  # don't leave an earlier attempt's hand standing
            log("world/hand", rr.Clear(recursive=True))
            self._hand_shown = False

        for key, value in (scalars or {}).items():
            if value is not None:  # e.g. a planner that predicts no entropy
                log(f"plots/{key}", rr.Scalars(float(value)))

    def _log_hand(self, result) -> None:
        self._log_hand_links("world/hand", result.palm_pose, float(result.grasp["spread"]), result.joint_angles)
        log = self._stream.log

        contacts = result.contacts
        points = _numpy(contacts.get("points", [])).reshape(-1, 3)
        normals = _numpy(contacts.get("normals", [])).reshape(-1, 3)
        forces = _numpy(contacts.get("forces", [])).reshape(-1)
        lengths = np.minimum(CONTACT_ARROW_PER_NEWTON * np.abs(forces), CONTACT_ARROW_MAX)
        log(
            "world/hand/contacts",  # world frame: "world/hand" itself carries no transform
            rr.Arrows3D(origins=points, vectors=normals * lengths[:, None], colors=[_CONTACT_COLOR] * len(points)),
            rr.AnyValues(force=forces, link=[str(link) for link in contacts.get("links", [])]),
        )
        self._hand_shown = True

    def _log_hand_links(self, root: str, palm_pose, spread: float, joint_angles) -> None:
        """The palm at ``<root>/palm`` (world pose) and the six finger links under it."""
        import torch

        from probgrasp.kinematics import HandKinematics

        if self._kinematics is None:
            self._kinematics = HandKinematics()
        kin = self._kinematics
        th = kin.from_readings(torch.tensor([spread]), torch.tensor([list(joint_angles)]))
        T_palm_link = kin.frames(th, FINGER_LINKS)[0].numpy()  # (6, 4, 4)
        log = self._stream.log
        palm_pose = _numpy(palm_pose)
        log(
            f"{root}/palm",
            rr.Transform3D(translation=palm_pose[:3], quaternion=_rr_quaternion(palm_pose[3:])),
            rr.Boxes3D(half_sizes=[np.asarray(hand.PALM_SIZE) / 2], colors=[_PALM_COLOR], fill_mode="solid"),
        )
        for name, T in zip(FINGER_LINKS, T_palm_link):
            size = np.asarray(hand.PROXIMAL_SIZE if name.endswith("prox") else hand.DISTAL_SIZE)
            log(
                f"{root}/palm/{name}",
                rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]),
                rr.Boxes3D(half_sizes=[size / 2], centers=[[0.0, 0.0, size[2] / 2]], colors=[_FINGER_COLOR], fill_mode="solid"),
            )

    def log_trajectory(self, attempt: int, result) -> None:
        """Replay an attempt's ``result.trajectory`` on the ``sim_time`` timeline (seconds within
        the attempt): the object's full 3-D pose at ``world/sim/object`` and the hand at
        ``world/sim/hand``."""
        self._check_open()
        if not self._sim_geometry_logged:
            self._stream.log("world/sim/object/geometry", *_object_geometry(self.spec), static=True)
            self._sim_geometry_logged = True
        spread = float(result.grasp["spread"])
        for frame in result.trajectory:
            self._stream.set_time(ATTEMPT_TIMELINE, sequence=int(attempt))
            self._stream.set_time(SIM_TIMELINE, duration=float(frame["t"]))
            pose = _numpy(frame["object"])
            self._stream.log("world/sim/object", rr.Transform3D(translation=pose[:3], quaternion=_rr_quaternion(pose[3:])))
            self._log_hand_links("world/sim/hand", frame["palm"], spread, frame["joints"])
        self._stream.reset_time()

    # --- life cycle ---

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"the recorder of {self.path} is closed")

    def close(self) -> None:
        """Flush everything to disk and move the file to ``path``; closing twice is harmless."""
        if self._closed:
            return
        self._closed = True
        self._stream.flush()
        self._stream.disconnect()  # closes the file sink, which writes the footer
        try:
            os.replace(self._partial, self.path)
        except OSError:
            self._partial.unlink(missing_ok=True)
            raise

    def abort(self) -> None:
        """Drop the recording: nothing is written under ``path`` and the partial file goes."""
        if self._closed:
            return
        self._closed = True
        self._stream.disconnect()
        self._partial.unlink(missing_ok=True)

    def __enter__(self) -> "EpisodeRecorder":
        return self

    def __exit__(self, exc_type, *exc_info) -> None:
        # An episode that failed (or was interrupted) leaves no recording, not half of one.
        if exc_type is None:
            self.close()
        else:
            self.abort()


def check_recording_path(path) -> Path:
    """``path`` as a ``Path`` if a recording can be written there: not an existing directory,
    no file where a parent directory should be, on a writable file system
    (``probgrasp.io.check_output_dir``). Checked before any work starts."""
    if isinstance(path, bool) or not isinstance(path, (str, os.PathLike)) or str(path) == "":
        raise TypeError(f"recording must be a file path (str or Path), got {type(path).__name__}: {path!r}")
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"recording {path} is a directory; give a file path such as {path / 'episode.rrd'}")
    check_output_dir(path.parent, f"recording {path}: directory")
    return path


def _plain(column) -> list:
    """A pyarrow column as Python values; timestamps and durations as integer nanoseconds."""
    import pyarrow as pa

    if pa.types.is_timestamp(column.type) or pa.types.is_duration(column.type):
        column = column.cast(pa.int64())
    return column.to_pylist()


def read_recording(path) -> dict:
    """Read an ``.rrd`` file back: ``{entity_path: {column: [value per row, ...]}, "timelines": {...}}``.

    Entity paths are written as they were logged (``"world/belief/particles"``, no leading
    slash). Each entity's rows are in the order they were logged; its columns are its component
    columns as rerun names them in a chunk (``"Points3D:positions"``, ``"Scalars:scalars"``, an
    ``AnyValues`` component by its bare name such as ``"weight"``), each value the row's batch
    as a list (one entry per point, box, ...); its timelines' columns (``"attempt"``, and
    ``"log_time"`` in integer nanoseconds); and ``"static"``, a bool per row. A row without a
    column holds ``None`` there. ``"timelines"`` maps each timeline to its sorted distinct values.
    """
    rows: dict[str, list[tuple[bytes, dict]]] = {}
    timelines: dict[str, set] = {}
    for chunk in rr.chunk.RrdReader(path).stream():
        batch = chunk.to_record_batch()
        columns = {}
        row_ids = [b""] * batch.num_rows
        for field, column in zip(batch.schema, batch.columns):
            kind = (field.metadata or {}).get(b"rerun:kind", b"").decode()
            if kind == "control":
                row_ids = column.to_pylist()
            elif kind in ("index", "data"):
                columns[field.name] = _plain(column)
                if kind == "index":
                    timelines.setdefault(field.name, set()).update(v for v in columns[field.name] if v is not None)
        entity_rows = rows.setdefault(chunk.entity_path.lstrip("/"), [])
        for k, row_id in enumerate(row_ids):
            row = {name: values[k] for name, values in columns.items()}
            row["static"] = chunk.is_static
            entity_rows.append((row_id, row))

    recording: dict = {}
    for entity, entity_rows in rows.items():
        entity_rows.sort(key=lambda item: item[0])  # row ids grow in logging order
        names = list(dict.fromkeys(name for _, row in entity_rows for name in row))
        recording[entity] = {name: [row.get(name) for _, row in entity_rows] for name in names}
    recording["timelines"] = {name: sorted(values) for name, values in timelines.items()}
    return recording


def _has_display() -> bool:
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


# The first bytes of every rerun recording file (its format's FourCC: "RRF" and a version digit).
RRD_MAGIC = b"RRF"


def is_recording(path) -> bool:
    """Whether ``path`` is a file that starts as a rerun recording does (``RRD_MAGIC``)."""
    path = Path(path)
    if not path.is_file():
        return False
    with open(path, "rb") as f:
        return f.read(len(RRD_MAGIC)) == RRD_MAGIC


def view(path, *, web: bool = False) -> int:
    """Open ``path`` in the rerun viewer and wait for it to close; returns its exit code.

    ``web=True`` serves the web viewer instead (no display needed). For a path that is not a
    recording (``is_recording``), without a display (no ``DISPLAY`` or ``WAYLAND_DISPLAY`` on
    Linux) or a ``rerun`` executable, prints why to stderr and returns 1.
    """
    path = Path(path)
    if not is_recording(path):
        print(f"no recording at {path}" if not path.is_file() else f"{path} is not a rerun recording (.rrd)", file=sys.stderr)
        return 1
    if not web and not _has_display():
        print(f"no display (DISPLAY / WAYLAND_DISPLAY unset) to show {path}; copy it to a machine with one and run `rerun {path}`, or use web=True", file=sys.stderr)
        return 1
    executable = Path(sys.executable).parent / "rerun"
    executable = str(executable) if executable.is_file() else shutil.which("rerun")
    if executable is None:
        print("no `rerun` executable found (pip install rerun-sdk)", file=sys.stderr)
        return 1
    command = [executable, str(path)] + (["--web-viewer"] if web else [])
    return subprocess.call(command)
