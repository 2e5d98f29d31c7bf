"""A recipe file: everything that builds one object's models, declared once (TOML).

::

    object = "box"             # a shipped object, or a user object described in the models directory
    world = "pybullet"         # where every grasp of the recipe is simulated: "pybullet" or "mujoco"

    [models]                   # the GPs of each grasp type (probgrasp.gp.models.TrainConfig)
    types = ["side", "top"]
    num_inducing = 32
    iterations = 400
    lr = 0.03
    seed = 0                   # fit seed: the GPs' initialisations and the train/held-out split

    [data]                     # round 1: relative poses from the training mixture (probgrasp.gp.dataset)
    grasps = 2400              # per grasp type
    seed = 0

    [episodes]                 # what every round of episodes below shares
    particles = 500
    candidates = 60            # planner candidates per decision
    readings = 8               # simulated readings per candidate (informative planners)
    attempts = 3               # every attempt is made, held or not

    [planned]                  # round 2: the attempts of episodes under the planners, with round 1's
    planners = ["stability", "informative"]     # models, join the training data where beliefs put grasps
    uncertainty = ["large", "very_large"]
    episodes = 100             # per planner and level
    seed = 100

    [fit]                      # the likelihood's calibration (shared error, rate) on held-out episodes
    planners = ["stability", "informative"]
    uncertainty = ["large", "very_large"]
    episodes = 100
    seed = 200

    [report]                   # the calibration report: poses and seeds that no fit saw
    planners = ["stability"]
    uncertainty = ["large"]
    episodes = 200
    seed = 300

Models are per world: every grasp of the data and of the episodes is made in ``world`` (``"mujoco"``
needs the mujoco package), recorded in the sidecar (``world``).

Seeds have jobs: ``models.seed``, ``data.seed``, ``planned.seed`` and ``fit.seed`` are fit seeds;
``report.seed`` is read once, after every choice. ``Recipe.sha256`` is the hash of the file's
bytes, recorded in the checkpoint's sidecar and the likelihood's calibration record.
"""

from __future__ import annotations

import hashlib
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path

from probgrasp.priors import PRIORS
from probgrasp.sim.installed import DEFAULT_WORLD

GRASP_TYPES = ("side", "top")
WORLDS = ("pybullet", "mujoco")  # the simulators a recipe can build in (probgrasp.sim.worlds)


class RecipeError(ValueError):
    """A recipe file that cannot be built: unreadable, an unknown key, a value out of range."""


@dataclass(frozen=True)
class ModelsSpec:
    types: tuple[str, ...] = GRASP_TYPES
    num_inducing: int = 32
    iterations: int = 400
    lr: float = 0.03
    seed: int = 0


@dataclass(frozen=True)
class DataSpec:
    grasps: int = 2400
    seed: int = 0


@dataclass(frozen=True)
class EpisodeSpec:
    particles: int = 500
    candidates: int = 60
    readings: int = 8
    attempts: int = 3


@dataclass(frozen=True)
class RoundSpec:
    """A round of episodes: ``episodes`` per planner and uncertainty level."""

    planners: tuple[str, ...] = ("stability", "informative")
    uncertainty: tuple[str, ...] = ("large", "very_large")
    episodes: int = 100
    seed: int = 100


@dataclass(frozen=True)
class Recipe:
    object: str
    models: ModelsSpec = field(default_factory=ModelsSpec)
    data: DataSpec = field(default_factory=DataSpec)
    episodes: EpisodeSpec = field(default_factory=EpisodeSpec)
    planned: RoundSpec = field(default_factory=lambda: RoundSpec(seed=100))
    fit: RoundSpec = field(default_factory=lambda: RoundSpec(seed=200))
    report: RoundSpec = field(default_factory=lambda: RoundSpec(planners=("stability",), uncertainty=("large",), episodes=200, seed=300))
    world: str = "pybullet"
    text: str = ""  # the file's text (what the hash covers)

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()

    def to_dict(self) -> dict:
        out = asdict(self)
        out.pop("text")
        return out

    def to_toml(self) -> str:
        """The recipe as a TOML file (what ``write`` saves; ``load`` of it gives this recipe)."""
        def value(v):
            if isinstance(v, str):
                return f'"{v}"'
            if isinstance(v, (list, tuple)):
                return "[" + ", ".join(value(x) for x in v) + "]"
            return repr(v)

        lines = [f'object = "{self.object}"', f'world = "{self.world}"']
        for section in ("models", "data", "episodes", "planned", "fit", "report"):
            lines.append(f"\n[{section}]")
            lines += [f"{k} = {value(v)}" for k, v in asdict(getattr(self, section)).items()]
        return "\n".join(lines) + "\n"


def _positive_int(value, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise RecipeError(f"{where} must be a positive integer, got {value!r}")
    return value


def _seed(value, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < 2**31:
        raise RecipeError(f"{where} must be an integer in [0, 2^31), got {value!r}")
    return value


def _names(value, allowed, where: str) -> tuple[str, ...]:
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise RecipeError(f"{where} must be a non-empty list of names, got {value!r}")
    unknown = [v for v in value if allowed is not None and v not in allowed]
    if unknown:
        raise RecipeError(f"{where}: unknown {unknown}; known: {', '.join(allowed)}")
    return tuple(value)


def _section(data: dict, name: str, cls, where: str):
    raw = data.get(name, {})
    if not isinstance(raw, dict):
        raise RecipeError(f"{where}: [{name}] must be a table")
    known = set(cls.__dataclass_fields__)
    unknown = sorted(set(raw) - known)
    if unknown:
        raise RecipeError(f"{where}: [{name}] has unknown key(s) {unknown}; known: {', '.join(sorted(known))}")
    return raw


def parse(text: str, where: str = "recipe") -> Recipe:
    """A ``Recipe`` from TOML text; ``RecipeError`` naming the key for anything wrong."""
    from probgrasp.planning.planners import parse_method

    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise RecipeError(f"{where} is not valid TOML: {e}") from None
    unknown = sorted(set(data) - {"object", "world", "models", "data", "episodes", "planned", "fit", "report"})
    if unknown:
        raise RecipeError(f"{where} has unknown key(s) {unknown}")
    obj = data.get("object")
    if not isinstance(obj, str) or not obj:
        raise RecipeError(f"{where} needs object = \"NAME\"")
    world = data.get("world", "pybullet")
    if world not in WORLDS:
        raise RecipeError(f"{where}: world must be one of {', '.join(WORLDS)} (a simulator: the recipe makes the grasps it asks for), "
                          f"got {world!r}")
    m = _section(data, "models", ModelsSpec, where)
    models = ModelsSpec(types=_names(m.get("types", list(GRASP_TYPES)), GRASP_TYPES, f"{where}: models.types"),
                        num_inducing=_positive_int(m.get("num_inducing", 32), f"{where}: models.num_inducing"),
                        iterations=_positive_int(m.get("iterations", 400), f"{where}: models.iterations"),
                        lr=float(m.get("lr", 0.03)), seed=_seed(m.get("seed", 0), f"{where}: models.seed"))
    if not 0 < models.lr < 1:
        raise RecipeError(f"{where}: models.lr must be in (0, 1), got {models.lr}")
    d = _section(data, "data", DataSpec, where)
    data_spec = DataSpec(grasps=_positive_int(d.get("grasps", 2400), f"{where}: data.grasps"), seed=_seed(d.get("seed", 0), f"{where}: data.seed"))
    e = _section(data, "episodes", EpisodeSpec, where)
    episodes = EpisodeSpec(**{k: _positive_int(e.get(k, getattr(EpisodeSpec(), k)), f"{where}: episodes.{k}") for k in EpisodeSpec.__dataclass_fields__})
    rounds = {}
    for name, default in (("planned", RoundSpec(seed=100)), ("fit", RoundSpec(seed=200)),
                          ("report", RoundSpec(planners=("stability",), uncertainty=("large",), episodes=200, seed=300))):
        r = _section(data, name, RoundSpec, where)
        planners = _names(r.get("planners", list(default.planners)), None, f"{where}: {name}.planners")
        for p in planners:
            try:
                parse_method(p)
            except ValueError as err:
                raise RecipeError(f"{where}: {name}.planners: {err}") from None
        rounds[name] = RoundSpec(planners=planners, uncertainty=_names(r.get("uncertainty", list(default.uncertainty)), tuple(PRIORS), f"{where}: {name}.uncertainty"),
                                 episodes=_positive_int(r.get("episodes", default.episodes), f"{where}: {name}.episodes"),
                                 seed=_seed(r.get("seed", default.seed), f"{where}: {name}.seed"))
    seeds = {name: rounds[name].seed for name in rounds}
    if len(set(seeds.values())) < len(seeds):
        raise RecipeError(f"{where}: the planned, fit and report rounds need seeds of their own (their episodes must differ), got {seeds}")
    return Recipe(obj, models, data_spec, episodes, rounds["planned"], rounds["fit"], rounds["report"], world, text)


def load(path) -> Recipe:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise RecipeError(f"cannot read the recipe {path}: {e}") from None
    return parse(text, str(path))


def default_recipe(object_name: str, grasps: int | None = None, types: tuple[str, ...] | None = None, iterations: int | None = None,
                   num_inducing: int | None = None, episodes: int | None = None, particles: int | None = None,
                   world: str = DEFAULT_WORLD) -> Recipe:
    """The defaults for a user's own object (``probgrasp train --mesh``): sized to finish in well
    under 45 minutes on 2 cores, report included. Any argument given replaces its default:
    ``grasps`` per type in round 1, the grasp ``types``, the GPs' ``iterations`` and
    ``num_inducing``, the ``episodes`` per planner and level of every round, their ``particles``;
    ``world`` is where its grasps are simulated (``WORLDS``)."""
    models = ModelsSpec(types=types or GRASP_TYPES, iterations=iterations or ModelsSpec.iterations, num_inducing=num_inducing or ModelsSpec.num_inducing)
    recipe = Recipe(object_name, models=models, data=DataSpec(grasps=grasps or 1500), episodes=EpisodeSpec(particles=particles or EpisodeSpec.particles),
                    planned=RoundSpec(uncertainty=("large",), episodes=episodes or 40, seed=100),
                    fit=RoundSpec(episodes=episodes or 40, seed=200),
                    report=RoundSpec(planners=("stability",), uncertainty=("large",), episodes=episodes or 200, seed=300), world=world)
    return parse(recipe.to_toml(), f"the default recipe of {object_name}")
