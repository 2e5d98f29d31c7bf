"""The likelihood's calibration record (``likelihood.json`` beside a checkpoint): what the recipe
fits per grasp type on simulated episodes, the shared error's ``share`` and ``lengthscale`` and
the type's learning ``rate``."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from probgrasp.io import atomic_write


@dataclass(frozen=True)
class TypeCalibration:
    """What the recipe fits for one grasp type on simulated episodes: the ``share`` of the
    readings' non-function error that attempts at nearby relative poses repeat, its kernel's
    ``lengthscale`` ``(x m, y m, theta rad)``, and the learning rate ``rate`` (1: the likelihood
    as it is) with its 95% interval."""

    share: float = 0.0
    lengthscale: tuple[float, float, float] = (0.01, 0.01, 0.2)
    rate: float = 1.0
    rate_interval: tuple[float, float] | None = None

    def __post_init__(self):
        if not (isinstance(self.share, (int, float)) and 0.0 <= self.share < 1.0):
            raise ValueError(f"TypeCalibration.share must be in [0, 1), got {self.share!r}")
        if len(self.lengthscale) != 3 or not all(isinstance(v, (int, float)) and math.isfinite(v) and v > 0 for v in self.lengthscale):
            raise ValueError(f"TypeCalibration.lengthscale must be 3 positive numbers (x m, y m, theta rad), got {self.lengthscale!r}")
        if not (isinstance(self.rate, (int, float)) and math.isfinite(self.rate) and self.rate > 0):
            raise ValueError(f"TypeCalibration.rate must be a positive number, got {self.rate!r}")
        object.__setattr__(self, "lengthscale", tuple(float(v) for v in self.lengthscale))
        if self.rate_interval is not None:
            object.__setattr__(self, "rate_interval", tuple(float(v) for v in self.rate_interval))


CALIBRATION_KIND = "probgrasp-likelihood-calibration"
CALIBRATION_VERSION = 1
CALIBRATION_FILE = "likelihood.json"


@dataclass(frozen=True)
class Calibration:
    """The typed, versioned record beside a checkpoint (``<object>/likelihood.json``) that says
    how the likelihood reads the models: a ``TypeCalibration`` per grasp type, the sha256 of the
    checkpoint it was fitted for and of the recipe that produced it, and what it was fitted on
    (``fit``: seeds, episodes, scores)."""

    types: dict[str, TypeCalibration]
    checkpoint_sha256: str | None = None
    recipe_sha256: str | None = None
    fit: dict = field(default_factory=dict)

    @classmethod
    def default(cls, grasp_types=()) -> "Calibration":
        """No shared error, rate 1, for every type (a checkpoint without a record; with no
        ``grasp_types``, for whatever type is asked)."""
        return cls({t: TypeCalibration() for t in grasp_types})

    def of(self, grasp_type: str) -> TypeCalibration:
        if not self.types:
            return TypeCalibration()
        try:
            return self.types[grasp_type]
        except KeyError:
            raise ValueError(f"the likelihood calibration has no grasp type {grasp_type!r}; it has {', '.join(self.types)}") from None

    def to_dict(self) -> dict:
        return {"kind": CALIBRATION_KIND, "format_version": CALIBRATION_VERSION, "checkpoint_sha256": self.checkpoint_sha256,
                "recipe_sha256": self.recipe_sha256, "fit": self.fit,
                "types": {t: {"share": c.share, "lengthscale": list(c.lengthscale), "rate": c.rate,
                              "rate_interval": None if c.rate_interval is None else list(c.rate_interval)} for t, c in self.types.items()}}

    def save(self, path) -> Path:
        return atomic_write(path, json.dumps(self.to_dict(), indent=2))

    @classmethod
    def from_dict(cls, data: dict, source: str = "the calibration record") -> "Calibration":
        if not isinstance(data, dict) or data.get("kind") != CALIBRATION_KIND:
            raise ValueError(f"{source} is not a likelihood calibration record (kind {CALIBRATION_KIND!r})")
        if data.get("format_version") != CALIBRATION_VERSION:
            raise ValueError(f"{source} has format version {data.get('format_version')!r}, this probgrasp reads {CALIBRATION_VERSION}")
        types = data.get("types")
        if not isinstance(types, dict) or not types:
            raise ValueError(f"{source} has no grasp types")
        try:
            parsed = {t: TypeCalibration(share=c["share"], lengthscale=tuple(c["lengthscale"]), rate=c["rate"],
                                         rate_interval=None if c.get("rate_interval") is None else tuple(c["rate_interval"]))
                      for t, c in types.items()}
        except (KeyError, TypeError) as e:
            raise ValueError(f"{source}: a grasp type's entry must have share, lengthscale and rate ({e})") from None
        return cls(parsed, data.get("checkpoint_sha256"), data.get("recipe_sha256"), data.get("fit") or {})

    @classmethod
    def load(cls, path) -> "Calibration":
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise ValueError(f"cannot read the likelihood calibration {path}: {e}") from None
        return cls.from_dict(data, str(path))
