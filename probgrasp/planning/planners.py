"""Planners: one interface, ``planner.decide(belief) -> Decision``.

* ``stability`` (paper, approach 1): the candidate with the highest expected stability;
* ``informative`` (paper, approach 2): if the best expected stability is below ``tau``, the
  candidate with the lowest expected posterior entropy (explore); otherwise the most stable
  (exploit). At exactly ``tau`` it exploits;
* ``mean_pose``: the best grasp for the belief's mean pose, as if it were the truth;
* ``no_update``: mean-pose planning on a belief that is never updated (the episode skips the
  update when ``planner.updates_belief`` is false);
* ``random``: a uniformly random candidate;
* ``hybrid``: maximises ``E[S] + lambda * (H(w) - E[H(w')])``, expected stability plus
  ``lambda`` times the expected information gain;
* ``lookahead``: maximises the value of this attempt and the best next one after a failure's
  readings, ``P(S | g) + (1 - P(S | g)) E_z[max_g' E[S | b'(z, fail), g']]``
  (``probgrasp.planning.lookahead``); it exploits when that is the most stable candidate;
* ``identify``: for a belief over the object's identity, while no object holds ``confidence``
  of it, the candidate with the lowest expected entropy of the identity after the attempt
  (``expected_object_entropy``); otherwise, and for a known object, as ``informative``;
* ``known_pose``: the oracle bound, told the true pose: the canonical grasp most likely to hold
  at it, from attempt ``from_attempt`` on (``stability`` before).

Options that make the information a planner buys a fair estimate (each off by default, so that
``informative`` is the paper's rule exactly): ``probe=1`` adds candidates where the belief's
hypotheses disagree (``probing_anchors``); ``shake=1`` puts the shake outcome among the simulated
readings; and for ``informative`` (and ``identify``), ``floor=F`` explores only among grasps whose
expected stability is at least ``F`` times the best, ``measure=logdet`` explores by the expected
log-determinant of the posterior covariance (``expected_logdet``) instead of the weight entropy,
and ``revalue=1`` values the chosen grasp with simulated readings independent of those that chose
it (the minimum of noisy estimates is optimistic: the winner's curse), reporting both.

A method is named by a spec, ``NAME`` or ``NAME@OPTION=VALUE[@OPTION=VALUE...]``
(``informative@tau=0.3``, ``lookahead@next_grasps=40``, ``informative@measure=logdet@probe=1``):
``parse_method`` splits it, ``make_planner`` accepts it.

Every decision reports the chosen grasp with its expected stability and expected entropy under
the current belief, and whether it explored or exploited. Every planner that simulates an update
does it with the belief's own likelihood object (``belief.likelihood``, or the one passed to
``decide``): the same density, the same rates, the same errors shared with earlier attempts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from probgrasp import checks
from probgrasp.belief import ParticleBelief, as_likelihood
from probgrasp.inference.summaries import discrete_entropy
from probgrasp.identity import ObjectLikelihood
from probgrasp.likelihood import SENSOR_HEADS
from probgrasp.planning.candidates import candidate_grasps, canonical_grasps, place_grasps
from probgrasp.planning.expected import (STABILITY_HEADS, entropy_particles, expected_entropy, expected_logdet, expected_object_entropy,
                                        expected_stability, next_attempt, realised_entropy, stable_prob)
from probgrasp.planning.lookahead import lookahead_values
from probgrasp.pose import Grasp, GraspSet, as_pose2d


@dataclass
class Decision:
    grasp: Grasp
    expected_stability: float
    expected_entropy: float
    mode: str  # "explore" or "exploit"
    index: int  # in the candidate set
    num_candidates: int
    # With ``revalue``, the expected entropy of the chosen grasp under the readings that chose it
    # (``expected_entropy`` is then from an independent set); None otherwise.
    chosen_entropy: float | None = None


# Entropies are computed on a systematic subsample of this many particles by default: over the
# planning benchmark's beliefs its choices lose little more against the full computation than
# the full computation with other simulated readings does (its own Monte Carlo noise), at a
# quarter of the cost at 1000 particles (``experiments.benchmark_planning``, ``subsample_accuracy``).
DEFAULT_ENTROPY_PARTICLES = 250
# Offset of the seed of the readings that value a chosen grasp (``revalue``) from those that chose
# it: far from every attempt's own seed ``seed + step``.
REVALUE_SEED_OFFSET = 7_919_000
MEASURES = ("entropy", "logdet")


@dataclass
class Planner:
    """Shared settings: ``num_grasps`` candidates, ``num_samples`` simulated readings per
    candidate for entropies, ``entropy_particles`` the particles entropies are computed on (a
    systematic subsample above it, ``DEFAULT_ENTROPY_PARTICLES`` by default; ``None``: all),
    ``seed`` for candidates and readings; ``probe``: candidates at the ``probing_anchors`` too;
    ``shake``: the shake outcome among the simulated (and realised) readings of entropies."""

    num_grasps: int = 200
    num_samples: int = 16
    seed: int = 0
    entropy_particles: int | None = DEFAULT_ENTROPY_PARTICLES
    probe: bool = False
    shake: bool = False
    name = "base"
    updates_belief = True
    oracle = False  # an oracle's decide takes the true pose (run_episode passes it)
    revalues = False  # whether decide values its choice on independent readings (``revalue``)

    def __post_init__(self) -> None:
        # Checked once here, never in the planners' inner loops.
        for field_name, low in (("num_grasps", 1), ("num_samples", 1)):
            value = getattr(self, field_name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{self.name} planner option {field_name} must be an int >= {low}, got {value!r}")
        checks.seed(self.seed, f"{self.name} planner seed")
        m = self.entropy_particles
        if m is not None and (isinstance(m, bool) or not isinstance(m, int) or m < 1):
            raise ValueError(f"{self.name} planner option entropy_particles must be None or an int >= 1, got {m!r}")
        for field_name in ("probe", "shake"):
            self._check_flag(field_name)

    def _check_flag(self, field_name: str) -> None:
        if not isinstance(getattr(self, field_name), bool):
            raise ValueError(f"{self.name} planner option {field_name} must be a bool (0 or 1 in a spec), got {getattr(self, field_name)!r}")

    def _check_real(self, field_name: str, low: float, high: float) -> None:
        value = getattr(self, field_name)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or not low <= value <= high:
            raise ValueError(f"{self.name} planner option {field_name} must be a finite number in [{low:g}, {high:g}], got {value!r}")

    def candidates(self, belief, likelihood) -> GraspSet:
        return candidate_grasps(belief, likelihood.grasp_types, self.num_grasps, seed=self.seed, probe=self.probe)

    def _entropy(self, belief, grasps: GraspSet, likelihood, step: int, seed_offset: int = 0) -> torch.Tensor:
        """Expected entropies ``(G,)`` with this planner's sample count, shake setting and
        per-attempt seed (plus ``seed_offset``: independent readings)."""
        return expected_entropy(belief, grasps, likelihood, num_samples=self.num_samples, seed=self.seed + step + seed_offset,
                                max_particles=self.entropy_particles, include_stable=self.shake)

    def realised_entropy(self, belief, grasp: Grasp, readings, likelihood=None, step: int = 0) -> float:
        """What this planner's expected entropy predicted for ``grasp`` at ``step``, realised: the
        discrete entropy after reweighting by the attempt's ``readings`` (the shake outcome only
        with ``shake``) on the same particles (``entropy_particles``), before any resampling."""
        likelihood = as_likelihood(likelihood) or belief.likelihood
        poses, log_w, labels = entropy_particles(belief, self.entropy_particles, self.seed + step)
        return realised_entropy(likelihood, belief, grasp, readings, poses, log_w, labels, include_stable=self.shake)

    def _decide(self, belief, likelihood, grasps: GraspSet, step: int) -> tuple[int, str, torch.Tensor | None, torch.Tensor | None]:
        raise NotImplementedError

    def decide(self, belief, likelihood=None, step: int = 0, grasps: GraspSet | None = None) -> Decision:
        """Plan the next grasp for ``belief`` under ``likelihood`` (the belief's own by default;
        learned models are read as their likelihood); ``step`` varies the random numbers per
        attempt; ``grasps`` replaces the planner's own candidates."""
        if not isinstance(belief, ParticleBelief):
            raise TypeError(f"belief must be a probgrasp.ParticleBelief, got {type(belief).__name__}")
        if grasps is not None and not isinstance(grasps, GraspSet):
            raise TypeError(f"grasps must be a probgrasp.pose.GraspSet (GraspSet.from_grasps([...])) or None, got {type(grasps).__name__}")
        if grasps is not None:
            grasps.check()
        if isinstance(step, bool) or not isinstance(step, int) or step < 0:
            raise ValueError(f"step must be an int >= 0, got {step!r}")
        likelihood = as_likelihood(likelihood) or belief.likelihood
        if likelihood is None:
            raise ValueError("the belief has no learned models: pass models= to ParticleBelief.from_prior (e.g. load_models('box'))")
        grasps = grasps if grasps is not None else self.candidates(belief, likelihood)
        index, mode, stability, entropy = self._decide(belief, likelihood, grasps, step)
        chosen = GraspSet(grasps.poses[index:index + 1], [grasps.approach[index]])
        s = float(stability[index]) if stability is not None else float(expected_stability(belief, chosen, likelihood)[0])
        chosen_h = None
        if self.revalues:
            # The readings that chose a grasp by its entropy flatter it; independent ones value it.
            chosen_h = float(entropy[index]) if entropy is not None else None
            h = float(self._entropy(belief, chosen, likelihood, step, REVALUE_SEED_OFFSET)[0])
        else:
            h = float(entropy[index]) if entropy is not None else float(self._entropy(belief, chosen, likelihood, step)[0])
        return Decision(grasps.grasp(index), s, h, mode, int(index), len(grasps), chosen_h)


@dataclass
class StabilityPlanner(Planner):
    name = "stability"

    def _decide(self, belief, likelihood, grasps, step):
        stability = expected_stability(belief, grasps, likelihood)
        return int(torch.argmax(stability)), "exploit", stability, None


@dataclass
class InformativePlanner(Planner):
    """``tau``: the expected-stability threshold below which the planner explores, in ``[0, 1]``
    (0 never explores; 1 explores unless a grasp is certain to hold). Exploring, it takes the
    candidate of the lowest expected ``measure`` (``entropy``, the paper's, or ``logdet``)
    among those whose expected stability is at least ``floor`` times the best (0: all, the
    paper's rule); ``revalue``: the module docstring."""

    tau: float = 0.6
    floor: float = 0.0
    measure: str = "entropy"
    revalue: bool = False
    name = "informative"

    def __post_init__(self) -> None:
        super().__post_init__()
        # An expected-stability threshold, a probability: 0 never explores, 1 explores unless a
        # grasp is certain to hold (the planning benchmark times the exploring step that way).
        self._check_real("tau", 0.0, 1.0)
        self._check_real("floor", 0.0, 1.0)
        self._check_flag("revalue")
        if self.measure not in MEASURES:
            raise ValueError(f"{self.name} planner option measure must be one of {', '.join(MEASURES)}, got {self.measure!r}")

    @property
    def revalues(self) -> bool:
        return self.revalue

    def _explore_values(self, belief, grasps, likelihood, step) -> torch.Tensor:
        if self.measure == "logdet":
            return expected_logdet(belief, grasps, likelihood, num_samples=self.num_samples, seed=self.seed + step,
                                   max_particles=self.entropy_particles, include_stable=self.shake)
        return self._entropy(belief, grasps, likelihood, step)

    def _decide(self, belief, likelihood, grasps, step):
        stability = expected_stability(belief, grasps, likelihood)
        if float(stability.max()) >= self.tau:
            return int(torch.argmax(stability)), "exploit", stability, None
        values = self._explore_values(belief, grasps, likelihood, step)
        allowed = stability >= self.floor * stability.max()  # the most stable candidate always is
        index = int(torch.argmin(torch.where(allowed, values.to(torch.float64), math.inf)))
        return index, "explore", stability, values if self.measure == "entropy" else None


@dataclass
class IdentifyPlanner(InformativePlanner):
    """``confidence``: the probability of the most probable object below which the planner
    explores for the identity (its expected entropy, shake outcome included) rather than for
    the pose; ``tau`` as ``informative`` once it is that sure (or knows the object)."""

    confidence: float = 0.9
    name = "identify"

    def __post_init__(self) -> None:
        super().__post_init__()
        self._check_real("confidence", 0.0, 1.0)

    def _decide(self, belief, likelihood, grasps, step):
        if getattr(belief, "object_labels", None) is None or max(belief.object_probs().values()) >= self.confidence:
            return super()._decide(belief, likelihood, grasps, step)
        stability = expected_stability(belief, grasps, likelihood)
        identity = expected_object_entropy(belief, grasps, likelihood, num_samples=self.num_samples, seed=self.seed + step,
                                           max_particles=self.entropy_particles)
        # The decision reports the pose entropy of its choice, as every planner's does.
        return int(torch.argmin(identity)), "explore", stability, None


@dataclass
class HybridPlanner(Planner):
    """``lam``: weight of the expected information gain (nats) against expected stability."""

    lam: float = 0.2
    name = "hybrid"

    def __post_init__(self) -> None:
        super().__post_init__()
        self._check_real("lam", 0.0, math.inf)

    def _decide(self, belief, likelihood, grasps, step):
        stability = expected_stability(belief, grasps, likelihood)
        entropy = self._entropy(belief, grasps, likelihood, step)
        # The gain is measured on the particles the expected entropy was computed on.
        prior = float(discrete_entropy(entropy_particles(belief, self.entropy_particles, self.seed + step)[1]))
        gain = prior - entropy
        index = int(torch.argmax(stability + self.lam * gain))
        mode = "exploit" if index == int(torch.argmax(stability)) else "explore"
        return index, mode, stability, entropy


@dataclass
class LookaheadPlanner(Planner):
    """``next_grasps``: how many candidates the second attempt may choose from
    (``probgrasp.planning.lookahead.next_grasp_set``). The value is computed on
    ``entropy_particles`` particles when set (a systematic subsample), its readings are
    ``num_samples`` per candidate."""

    next_grasps: int = 40
    name = "lookahead"

    def __post_init__(self) -> None:
        super().__post_init__()
        value = self.next_grasps
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{self.name} planner option next_grasps must be an int >= 1, got {value!r}")

    def values(self, belief, likelihood, grasps: GraspSet, step: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
        """Lookahead values ``(G,)`` of ``grasps`` and the next-grasp indices ``(M,)``."""
        likelihood = as_likelihood(likelihood) or belief.likelihood
        poses, log_w, labels = entropy_particles(belief, self.entropy_particles, self.seed + step)
        predictive = next_attempt(likelihood, belief, grasps, poses, labels, STABILITY_HEADS + SENSOR_HEADS)
        return lookahead_values(predictive, log_w, num_samples=self.num_samples, seed=self.seed + step, num_next=self.next_grasps)

    def _decide(self, belief, likelihood, grasps, step):
        values, _ = self.values(belief, likelihood, grasps, step)
        stability = expected_stability(belief, grasps, likelihood)
        index = int(torch.argmax(values))
        return index, "exploit" if index == int(torch.argmax(stability)) else "explore", stability, None


@dataclass
class MeanPosePlanner(Planner):
    """The canonical grasps at the belief's mean, scored as if the mean were the true pose (and,
    over the object's identity, the most probable object the true one)."""

    name = "mean_pose"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.probe:
            raise ValueError(f"{self.name} plans at the belief's mean only: option probe does not apply")

    def candidates(self, belief, likelihood) -> GraspSet:
        likelihood = _most_probable(belief, likelihood)
        return place_grasps(belief.mean()[None], canonical_grasps(likelihood.grasp_types, likelihood.object_name))

    def _decide(self, belief, likelihood, grasps, step):
        at_mean = stable_prob(_most_probable(belief, likelihood), grasps, belief.mean()[None], None)  # (G, 1)
        return int(torch.argmax(at_mean[:, 0])), "exploit", None, None


def _most_probable(belief, likelihood):
    """The most probable object's likelihood, for an ``ObjectLikelihood``; ``likelihood`` otherwise."""
    return likelihood.of(belief.most_probable_object()) if isinstance(likelihood, ObjectLikelihood) else likelihood


@dataclass
class NoUpdatePlanner(MeanPosePlanner):
    name = "no_update"
    updates_belief = False


@dataclass
class RandomPlanner(Planner):
    name = "random"

    def _decide(self, belief, likelihood, grasps, step):
        g = torch.Generator().manual_seed(self.seed * 7919 + step)
        return int(torch.randint(len(grasps), (1,), generator=g)), "explore", None, None


@dataclass
class KnownPosePlanner(Planner):
    """The oracle bound, not a planner a robot can run: it is told the object's true pose.

    From attempt ``from_attempt`` on (1: from the first) it takes the canonical grasp at the true
    pose that the learned models give the highest probability of holding there, as
    ``mean_pose`` does at the belief's mean; before that it plans as ``stability`` on the belief
    (a first grasp must be planned from the prior). Its mean attempts bound every planner's from
    below (``from_attempt=1``); with ``from_attempt=2`` they bound what the first attempt's
    information could win. ``decide`` needs ``true_pose``; a belief over the object's identity
    is refused (the oracle knows one object's pose)."""

    from_attempt: int = 1
    name = "known_pose"
    oracle = True

    def __post_init__(self) -> None:
        super().__post_init__()
        checks.integer(self.from_attempt, f"{self.name} planner option from_attempt", 1)
        self._truth: torch.Tensor | None = None  # (3,) while deciding with the true pose

    def decide(self, belief, likelihood=None, step: int = 0, grasps: GraspSet | None = None, true_pose=None) -> Decision:
        """As ``Planner.decide``; ``true_pose`` the object's pose now (``Pose2D``, ``(x, y, theta)``)."""
        knows = isinstance(step, int) and not isinstance(step, bool) and step + 1 >= self.from_attempt
        if knows:
            if true_pose is None:
                raise ValueError(f"{self.name} plans with the true pose from attempt {self.from_attempt}: pass true_pose= (run_episode does)")
            if getattr(belief, "object_labels", None) is not None:
                raise ValueError(f"{self.name} knows one object's pose; the belief is over the object's identity")
            self._truth = torch.tensor(as_pose2d(true_pose, "true_pose").tolist(), dtype=torch.float64)
        try:
            return super().decide(belief, likelihood, step, grasps)
        finally:
            self._truth = None

    def candidates(self, belief, likelihood) -> GraspSet:
        if self._truth is None:
            return super().candidates(belief, likelihood)
        return place_grasps(self._truth[None], canonical_grasps(likelihood.grasp_types, likelihood.object_name))

    def _decide(self, belief, likelihood, grasps, step):
        if self._truth is None:
            stability = expected_stability(belief, grasps, likelihood)
            return int(torch.argmax(stability)), "exploit", stability, None
        at_truth = stable_prob(likelihood, grasps, self._truth[None], None)[:, 0]
        return int(torch.argmax(at_truth)), "exploit", None, None


PLANNERS = {p.name: p for p in (InformativePlanner, StabilityPlanner, MeanPosePlanner, NoUpdatePlanner, RandomPlanner, HybridPlanner,
                                 LookaheadPlanner, IdentifyPlanner, KnownPosePlanner)}


def planner_options(name: str) -> tuple[str, ...]:
    """The options a spec or ``planner_options`` may set for planner ``name`` (not its seed: an
    episode's)."""
    return tuple(f for f in PLANNERS[name].__dataclass_fields__ if f != "seed")


def parse_method(spec: str) -> tuple[str, dict]:
    """``"NAME"`` or ``"NAME@OPTION=VALUE[@OPTION=VALUE...]"`` -> ``(name, options)``; values are
    ints (``next_grasps=40``) or floats (``tau=0.3``), ``entropy_particles=none`` is ``None``, a
    flag is 0 or 1 (``probe=1``), a word option is its text (``measure=logdet``).
    An unknown planner or option, a repeated option or a value that is not a number raises
    ``ValueError`` naming it; the values' ranges are the planner's to check (``make_planner``)."""
    if not isinstance(spec, str):
        raise ValueError(f"method must be a string NAME or NAME@OPTION=VALUE, got {spec!r}")
    name, *assignments = spec.strip().split("@")
    if name not in PLANNERS:
        raise ValueError(f"unknown method {name!r}; known: {', '.join(PLANNERS)}")
    known = planner_options(name)
    options: dict = {}
    for assignment in assignments:
        key, sep, text = (part.strip() for part in assignment.partition("="))
        if not sep or key not in known:
            raise ValueError(f"method {spec!r}: {assignment!r} is not OPTION=VALUE with an option of the {name} planner "
                             f"({', '.join(known)})")
        if key in options:
            raise ValueError(f"method {spec!r}: option {key} given twice")
        options[key] = _option_value(spec, key, text, PLANNERS[name].__dataclass_fields__[key].default)
    return name, options


def _option_value(spec: str, key: str, text: str, default):
    if isinstance(default, bool):
        if text.lower() in ("1", "true"):
            return True
        if text.lower() in ("0", "false"):
            return False
        raise ValueError(f"method {spec!r}: option {key} is a flag: 0 or 1, got {text!r}")
    if isinstance(default, str):
        return text
    if text.lower() == "none":
        return None
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"method {spec!r}: option {key} must be a number, got {text!r}") from None


def make_planner(method: str, **kwargs) -> Planner:
    """A planner by method spec (``parse_method``: a name, or a name with options) and keyword
    options; an unknown name lists the known ones, an option both in the spec and in ``kwargs``
    raises ``ValueError``."""
    name, options = parse_method(method)
    both = sorted(set(options) & set(kwargs))
    if both:
        raise ValueError(f"method {method!r} sets {', '.join(both)}, given again as keyword options")
    return PLANNERS[name](**options, **kwargs)
