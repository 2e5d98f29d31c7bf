"""Saving and loading an object's learned models, with checks that make a wrong model loud.

A checkpoint is ``<models dir>/<object>/models.pt`` (``torch.save`` of plain tensors and dicts,
loaded with ``weights_only=True``) and its JSON sidecar ``models.json``: format version,
object and hand fingerprints, library versions, seed, data size and hash, hyperparameters,
training time, held-out metrics, and the checkpoint file's sha256. Loading refuses (with
``CheckpointError`` naming the problem and the command that regenerates the file):

* a missing, truncated or corrupt file (unreadable, or its sha256 differs from the sidecar's),
  and a sidecar or checkpoint without the entries ``save_models`` writes;
* another format version;
* a checkpoint of another object than the one asked for;
* a checkpoint trained with another hand (URDF) or another object description (size, mass,
  friction) than this package's.

Both files are written to a temporary name and renamed, so a crash never leaves half a file.

Lookup by object name: the user's models directory first (``models_dir``, else
``$PROBGRASP_MODELS_DIR``, else the user's data directory: ``probgrasp.paths``), then the shipped
models. A user object's description (``object.json``) beside the checkpoint is read with it.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict
from pathlib import Path

import torch

from probgrasp.gp.models import HEAD_OUTPUTS, HEADS, GraspTypeModels, LearnedGraspModels, feature_dim
from probgrasp.gp.prediction import NUM_CONTINUOUS, NUM_JOINTS
from probgrasp.io import atomic_write
from probgrasp.paths import search_dirs, shipped_models_dir, user_models_dir
from probgrasp.sim.hand import HAND_URDF

FORMAT_VERSION = 3  # 3: warped-Gaussian marginals and the readings' correlation (no rates, stretches or offsets)
KIND = "probgrasp-grasp-models"


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be trusted: corrupt, truncated, mismatched or of another format."""


def regenerate_command(object_name: str) -> str:
    """The command that builds ``object_name``'s models: its shipped recipe, or for an object of
    one's own the default recipe on its mesh."""
    if (shipped_models_dir() / object_name / "recipe.toml").is_file():
        return f"probgrasp build-models --object {object_name}"
    return f"probgrasp train --mesh PATH --name {object_name}"


def checkpoint_path(object_name: str, models_dir=None) -> Path:
    """``<dir>/<object>/models.pt`` in the first of ``search_dirs(models_dir)`` that has one,
    else where a new one is written: in the user's models directory."""
    for directory in search_dirs(models_dir):
        if (directory / object_name / "models.pt").exists():
            return directory / object_name / "models.pt"
    return user_models_dir(models_dir) / object_name / "models.pt"


def sidecar_path(path: Path) -> Path:
    return Path(path).with_suffix(".json")


def hand_fingerprint() -> str:
    return hashlib.sha256(HAND_URDF.read_bytes()).hexdigest()


# The ObjectSpec fields that describe the physical object. Fields added later (model-side
# settings such as symmetries) must not silently invalidate every shipped checkpoint: a new
# physical field joins the fingerprint only where it differs from its default.
FINGERPRINT_FIELDS = ("name", "shape", "size", "mass", "friction", "grasp_height", "char_length", "footprint_radius", "mesh_urdf",
                      "rgba", "extras")
# A user object's geometry: in the fingerprint only when set, and then its files' hash stands
# for their location (a models directory may move).
OPTIONAL_FINGERPRINT_FIELDS = {"files_sha256": None, "center_of_mass": None, "origin_height": 0.0}


def object_fingerprint(object_name) -> str:
    """sha256 of an object's physical description (a name, or an ``ObjectSpec``)."""
    from probgrasp.sim.objects import get_object

    spec = asdict(get_object(object_name))
    described = {k: spec[k] for k in FINGERPRINT_FIELDS}
    described.update({k: spec[k] for k, default in OPTIONAL_FINGERPRINT_FIELDS.items() if spec[k] != default})
    if spec["files_sha256"] is not None:
        described["mesh_urdf"] = None
    return hashlib.sha256(json.dumps(described, sort_keys=True).encode()).hexdigest()


def _file_sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


SIDECAR_HEADER = ("kind", "format_version", "object", "grasp_types", "checkpoint_file", "checkpoint_sha256", "object_fingerprint",
                  "hand_fingerprint")  # written by save_models itself
PAYLOAD_KEYS = ("kind", "format_version", "object", "object_fingerprint", "hand_fingerprint", "types")  # the checkpoint's own


def resave_models(models: LearnedGraspModels, path: Path | str, metadata: dict) -> Path:
    """``save_models`` of models changed after loading, with the sidecar's ``metadata`` (the
    loaded one, amended) less the header ``save_models`` writes afresh (``SIDECAR_HEADER``)."""
    return save_models(models, path, {k: v for k, v in metadata.items() if k not in SIDECAR_HEADER})


def save_models(models: LearnedGraspModels, path: Path | str | None = None, metadata: dict | None = None, models_dir=None) -> Path:
    """Write ``models`` (and the sidecar) to ``path`` (default ``<user models dir>/<object>/models.pt``)."""
    import io

    path = Path(path) if path is not None else user_models_dir(models_dir) / models.object_name / "models.pt"
    payload = {
        "kind": KIND,
        "format_version": FORMAT_VERSION,
        "object": models.object_name,
        "object_fingerprint": object_fingerprint(models.object_name),
        "hand_fingerprint": hand_fingerprint(),
        "types": {name: m.state() for name, m in models.types.items()},
    }
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    data = buffer.getvalue()
    sidecar = {
        "kind": KIND,
        "format_version": FORMAT_VERSION,
        "object": models.object_name,
        "grasp_types": list(models.types),
        "checkpoint_file": path.name,
        "checkpoint_sha256": hashlib.sha256(data).hexdigest(),
        "object_fingerprint": payload["object_fingerprint"],
        "hand_fingerprint": payload["hand_fingerprint"],
        **(metadata if metadata is not None else models.metadata),
    }
    atomic_write(path, data)
    atomic_write(sidecar_path(path), json.dumps(sidecar, indent=2, sort_keys=True))
    models.metadata = sidecar
    return path


def load_models(object_name_or_path, expected_object: str | None = None, models_dir=None) -> LearnedGraspModels:
    """Load a checkpoint by object name (the user's models directory first, then the shipped
    ones: ``checkpoint_path``) or by path."""
    given = str(object_name_or_path)
    by_path = given.endswith(".pt") or "/" in given
    path = Path(given) if by_path else checkpoint_path(given, models_dir)
    if by_path and path.is_dir():
        # An object's directory (models/box): its checkpoint inside, if there is one.
        if not (path / "models.pt").is_file():
            raise FileNotFoundError(f"{path} is a directory without a models.pt; pass a checkpoint file (.pt), its object's "
                                    f"directory, or an object name")
        path = path / "models.pt"
    expected_object = expected_object or (None if by_path else given)
    hint = regenerate_command(expected_object or "NAME")
    if not path.exists():
        looked = "" if by_path else f" (looked in {', '.join(str(d) for d in search_dirs(models_dir))})"
        raise FileNotFoundError(f"no checkpoint at {path}{looked}; build one with `{hint}` (a shipped object: "
                                f"`probgrasp build-models --object NAME`)")
    try:
        sidecar = json.loads(sidecar_path(path).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise CheckpointError(f"checkpoint sidecar {sidecar_path(path)} is missing or unreadable ({e}); regenerate with `{hint}`") from e
    missing = list(SIDECAR_HEADER) if not isinstance(sidecar, dict) else [k for k in SIDECAR_HEADER if k not in sidecar]
    if missing:
        what = f"a JSON {type(sidecar).__name__}, not an object" if not isinstance(sidecar, dict) else f"without {', '.join(missing)}"
        raise CheckpointError(f"checkpoint sidecar {sidecar_path(path)} is {what}; regenerate with `{hint}`")
    if _file_sha256(path) != sidecar.get("checkpoint_sha256"):
        raise CheckpointError(f"checkpoint {path} is corrupt or truncated: its sha256 does not match {sidecar_path(path).name}; "
                              f"regenerate with `{hint}`")
    try:
        payload = torch.load(path, weights_only=True)
    except Exception as e:  # torch raises many types for a damaged file
        raise CheckpointError(f"checkpoint {path} cannot be read ({type(e).__name__}: {e}); regenerate with `{hint}`") from e
    if not isinstance(payload, dict) or payload.get("kind") != KIND:
        raise CheckpointError(f"{path} is not a probgrasp model checkpoint")
    if payload.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"checkpoint {path} has format version {payload.get('format_version')}, this probgrasp reads "
                              f"version {FORMAT_VERSION}; regenerate with `{hint}`")
    missing = [k for k in PAYLOAD_KEYS if k not in payload]
    if missing:
        raise CheckpointError(f"checkpoint {path} lacks {', '.join(missing)}; regenerate with `{hint}`")
    name = payload["object"]
    if (path.parent / "object.json").is_file():  # a user object: its description lies beside its models
        from probgrasp.sim.objects import read_object, register_object

        register_object(read_object(path.parent / "object.json"))
    if expected_object is not None and name != expected_object:
        raise CheckpointError(f"checkpoint {path} is for the {name!r}, not the {expected_object!r}")
    if payload["hand_fingerprint"] != hand_fingerprint():
        raise CheckpointError(f"checkpoint {path} was trained with a different hand (URDF changed since); regenerate with "
                              f"`{regenerate_command(name)}`")
    if payload["object_fingerprint"] != object_fingerprint(name):
        raise CheckpointError(f"checkpoint {path} was trained for a different {name!r} (size, mass or friction changed since); "
                              f"regenerate with `{regenerate_command(name)}`")
    check_payload_tensors(payload, path, hint)
    types = {t: GraspTypeModels.from_state(state) for t, state in payload["types"].items()}
    return LearnedGraspModels(name, types, sidecar, directory=path.parent)


def check_payload_tensors(payload: dict, path, hint: str) -> None:
    """Refuse a loaded checkpoint whose tensors cannot be right even though its hash matches
    (written by a buggy or diverged training run): every grasp type needs every head; every
    tensor must be finite (constraint bounds may be infinite) and lead with the head's output
    count; the inducing points must be ``(outputs, num_inducing, feature_dim)``; the sensor
    constants finite, ``closed_mean``/``closed_scale`` ``(6,)``, scales and degrees of freedom
    positive, ``reading_corr`` a ``(7, 7)`` correlation matrix. Raises ``CheckpointError``
    naming the entry."""
    def bad(what: str) -> CheckpointError:
        return CheckpointError(f"checkpoint {path}: {what}; regenerate with `{hint}`")

    types = payload.get("types")
    if not isinstance(types, dict) or not types:
        raise bad("it holds no grasp types")
    for name, state in types.items():
        if not isinstance(state, dict) or not isinstance(state.get("heads"), dict) or not isinstance(state.get("constants"), dict):
            raise bad(f"grasp type {name!r} has no heads or sensor constants")
        constants = state["constants"]
        for key, value in constants.items():
            if isinstance(value, torch.Tensor) and not torch.isfinite(value).all():
                raise bad(f"{name}.constants[{key!r}] holds NaN or infinite values")
        shapes = {"closed_mean": (NUM_JOINTS,), "closed_scale": (NUM_JOINTS,), "joint_df": (NUM_JOINTS,), "approach_df": (),
                  "reading_corr": (NUM_CONTINUOUS, NUM_CONTINUOUS)}
        for key, shape in shapes.items():
            t = constants.get(key)
            if not isinstance(t, torch.Tensor) or tuple(t.shape) != shape:
                raise bad(f"{name}.constants[{key!r}] must be a {shape} tensor, got {t if not isinstance(t, torch.Tensor) else tuple(t.shape)}")
        for key in ("closed_scale", "tie_scale", "free_scale", "joint_df", "approach_df"):
            if key in constants and not (torch.as_tensor(constants[key]) > 0).all():
                raise bad(f"{name}.constants[{key!r}] must be positive, got {torch.as_tensor(constants[key]).tolist()}")
        corr = constants["reading_corr"]
        if not (torch.allclose(corr, corr.T) and torch.allclose(corr.diagonal(), torch.ones(NUM_CONTINUOUS, dtype=corr.dtype))
                and bool((torch.linalg.eigvalsh(corr) > 0).all())):
            raise bad(f"{name}.constants['reading_corr'] must be a symmetric positive definite correlation matrix")
        missing = [h for h in HEADS if h not in state["heads"]]
        if missing:
            raise bad(f"grasp type {name!r} lacks the head(s) {missing}")
        dim = feature_dim(state.get("config", {}).get("symmetry", 1))
        for head in HEADS:
            saved, outputs = state["heads"][head], HEAD_OUTPUTS[head]
            m = saved.get("num_inducing")
            if isinstance(m, bool) or not isinstance(m, int) or m < 1:
                raise bad(f"{name}.{head}.num_inducing must be a positive int, got {m!r}")
            for part in ("model", "likelihood"):
                for key, t in saved.get(part, {}).items():
                    where = f"{name}.{head}.{part}[{key!r}]"
                    if not isinstance(t, torch.Tensor):
                        raise bad(f"{where} is not a tensor")
                    bound = "_constraint." in key  # a constraint's bound may be infinite, never NaN
                    if t.is_floating_point() and (torch.isnan(t).any() or (not bound and torch.isinf(t).any())):
                        raise bad(f"{where} holds NaN or infinite values")
                    if t.ndim > 0 and not bound and t.shape[0] != outputs:
                        raise bad(f"{where} has shape {tuple(t.shape)}; the {head} head has {outputs} output(s)")
            points = saved.get("model", {}).get("variational_strategy.inducing_points")
            if points is None or tuple(points.shape) != (outputs, m, dim):
                raise bad(f"{name}.{head} inducing points must have shape {(outputs, m, dim)}, got "
                          f"{None if points is None else tuple(points.shape)}")
