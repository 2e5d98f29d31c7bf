"""``GraspLikelihood``: an object's attempts scored jointly (each given the ones before it), the
stable probability, and the next attempt's readings for the planners (``next_attempt``)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from probgrasp.gp.prediction import NUM_CONTINUOUS, Prediction, Readings
from probgrasp.likelihood.attempt import (LIKELIHOOD_HEADS, _params_of, attempt_terms, sample_readings,
                                          standard_noise, unused_outputs)
from probgrasp.likelihood.calibration import CALIBRATION_FILE, Calibration
from probgrasp.likelihood.gaussian import (grouped_gaussian_log_prob, kronecker_gaussian_terms, masked_gaussian_terms, pose_kernel,
                                           present_covariance)
from probgrasp.pose import Grasp, Pose2D


def grasp_type(grasp: Grasp) -> str:
    """The models' key for a grasp: ``"side"``, ``"top"``, or e.g. ``"side@0.50"`` with a spread."""
    return grasp.approach if grasp.spread == 0 else f"{grasp.approach}@{grasp.spread:.2f}"


class GraspLikelihood:
    """The likelihood of one object's learned models (``LearnedGraspModels``) read with their
    ``Calibration`` (``Calibration.default`` without one).

    >>> lik = GraspLikelihood(load_models("box"), calibration)                     # doctest: +SKIP
    >>> lik.log_likelihood([(grasp, readings)], poses).shape                         # doctest: +SKIP
    torch.Size([1000])
    """

    def __init__(self, models, calibration: Calibration | None = None):
        self.models = models
        self.calibration = calibration if calibration is not None else Calibration.default(getattr(models, "grasp_types", ()))
        missing = [t for t in getattr(models, "grasp_types", ()) if self.calibration.types and t not in self.calibration.types]
        if missing:
            raise ValueError(f"the likelihood calibration of the {models.object_name} lacks grasp type(s) {missing}")

    @property
    def object_name(self) -> str:
        return self.models.object_name

    @property
    def grasp_types(self) -> tuple[str, ...]:
        return tuple(getattr(self.models, "grasp_types", ("side", "top")))

    @property
    def symmetry(self) -> int:
        return int(getattr(self.models, "symmetry", 1))

    def rate(self, kind: str) -> float:
        """The learning rate an update counts ``kind``'s readings with."""
        return self.calibration.of(kind).rate

    def _groups(self, attempts: list) -> dict[str, list[int]]:
        groups: dict[str, list[int]] = {}
        for t, (grasp, _) in enumerate(attempts):
            groups.setdefault(grasp_type(grasp), []).append(t)
        return groups

    def _type_terms(self, kind: str, attempts: list, poses: torch.Tensor, include_stable: bool):
        """One type's attempts at ``poses (N, 3)``: relative poses ``(N, T, 3)`` and ``AttemptTerms``
        stacked ``(N, T, ...)``."""
        frame = Pose2D.from_tensor(poses)
        r = torch.stack([g.relative(frame).as_tensor() for g, _ in attempts], dim=1)  # (N, T, 3)
        readings = Readings(*(torch.stack([getattr(z, name) for _, z in attempts]) for name in ("joint_angles", "pads", "approach", "stable")))
        params = _params_of(self.models, kind)
        pred = self.models.predict(r, kind, heads=LIKELIHOOD_HEADS, skip=frozenset() if params is None else unused_outputs(params, readings))
        terms = attempt_terms(pred, readings, include_stable)  # z (N, T, 7), present (T, 7)
        return r, terms

    def _kernel(self, kind: str, r: torch.Tensor) -> torch.Tensor:
        return pose_kernel(r[..., :, None, :], r[..., None, :, :], self.calibration.of(kind).lengthscale, self.symmetry)

    def _attempt_correlation(self, kind: str, r: torch.Tensor) -> torch.Tensor:
        """``R (N, T, T)`` of the module docstring for attempts at relative poses ``r (N, T, 3)``."""
        share = self.calibration.of(kind).share
        return share * self._kernel(kind, r) + (1.0 - share) * torch.eye(r.shape[-2], dtype=r.dtype)

    def attempt_log_likelihoods(self, attempts: list, poses: torch.Tensor, tempered: bool = True, include_stable: bool = True) -> torch.Tensor:
        """``(T, N)``: row ``t`` is ``log p(readings_t | readings of the attempts before t, O_i)`` at
        the poses ``(N, 3)``, each times its type's rate if ``tempered``; they sum to the joint
        ``log_likelihood``. ``attempts``: ``(Grasp, Readings)`` pairs, every one with readings."""
        poses = torch.as_tensor(poses, dtype=torch.float64)
        out = torch.zeros(len(attempts), poses.shape[0], dtype=torch.float64)
        for kind, ts in self._groups(attempts).items():
            r, terms = self._type_terms(kind, [attempts[t] for t in ts], poses, include_stable)
            N, T = terms.z.shape[:2]
            R = self._attempt_correlation(kind, r)
            if bool((terms.present == terms.present[:1]).all()):  # the same readings present in every attempt: Kronecker factors
                gauss = kronecker_gaussian_terms(terms.z, R, terms.reading_corr, terms.present[0]).sum(-1)
            else:  # the present readings' block of Sigma only
                keep = terms.present.reshape(-1).nonzero().reshape(-1)
                flat = torch.zeros(N, T * NUM_CONTINUOUS, dtype=terms.z.dtype)
                flat[:, keep] = masked_gaussian_terms(terms.z.reshape(N, -1)[:, keep], present_covariance(R, terms.reading_corr, keep),
                                                      torch.ones(len(keep), dtype=torch.bool))
                gauss = flat.reshape(N, T, NUM_CONTINUOUS).sum(-1)
            rows = terms.discrete + terms.jacobian + gauss  # (N, T)
            out[ts] = (rows * (self.rate(kind) if tempered else 1.0)).T
        return out

    def log_likelihood(self, attempts: list, poses: torch.Tensor, tempered: bool = True) -> torch.Tensor:
        """``(N,)``: ``log p(readings of every attempt | O_i)`` (tempered by the rates if asked)."""
        return self.attempt_log_likelihoods(attempts, poses, tempered).sum(0)

    def stable_prob(self, grasps, poses: torch.Tensor) -> torch.Tensor:
        """``(G, N)``: the probability that the shake test holds at each of ``grasps`` (a ``GraspSet``)
        for each particle pose ``(N, 3)``."""
        r = grasps.relative(torch.as_tensor(poses, dtype=torch.float64))
        out = torch.empty(r.shape[:2], dtype=torch.float64)
        for kind, index in grasps.types().items():
            out[index] = self.models.predict(r[index], kind, heads=("stable",)).stable_prob.to(torch.float64)
        return out

    def next_attempt(self, attempts: list, grasps, poses: torch.Tensor, heads: tuple[str, ...] = LIKELIHOOD_HEADS) -> "NextAttempts":
        """The predictive of one more attempt at each of the ``G`` candidate ``grasps`` (a
        ``GraspSet``) at the particles ``poses (N, 3)``, given ``attempts`` so far: per candidate
        type, the predictions ``(G_t, N)`` and the conditional mean ``(G_t, N, 7)`` and covariance
        ``(G_t, N, 7, 7)`` of its readings' warped residuals given the earlier attempts' of that type."""
        poses = torch.as_tensor(poses, dtype=torch.float64)
        r_all = grasps.relative(poses)  # (G, N, 3)
        groups = self._groups(attempts)
        parts = []
        for kind, index in grasps.types().items():
            r = r_all[index]
            params = _params_of(self.models, kind)
            pred = self.models.predict(r, kind, heads=heads, skip=frozenset() if params is None else unused_outputs(params))
            past = [attempts[t] for t in groups.get(kind, [])]
            mean, cov = self._conditional(kind, r, pred, past, poses)
            parts.append((index, NextAttempt(pred, mean, cov, self.rate(kind))))
        return NextAttempts(parts, len(grasps))

    def _conditional(self, kind: str, r: torch.Tensor, pred: Prediction, past: list, poses: torch.Tensor):
        """Mean ``(G, N, 7)`` and covariance ``(G, N, 7, 7)`` of a new attempt's ``z`` at ``r (G, N, 3)``
        given the ``past`` attempts of the same type (``poses (N, 3)``): the Gaussian conditional of
        ``Sigma``, whose cross-covariance with attempt ``t`` is ``share k(r, r_t) C``."""
        C = pred.params.reading_corr.to(torch.float64)
        G, N = r.shape[:2]
        share = self.calibration.of(kind).share
        if not past or share == 0.0:
            return None, C  # the readings' own correlation, the same at every candidate and particle
        r_past, terms = self._type_terms(kind, past, poses, include_stable=False)
        keep = terms.present.reshape(-1).nonzero().reshape(-1)  # the past's present readings, (P,) of 7T
        if len(keep) == 0:
            return None, C
        sigma = present_covariance(self._attempt_correlation(kind, r_past), C, keep)  # (N, P, P)
        L = torch.linalg.cholesky(sigma + 1e-9 * torch.eye(len(keep), dtype=sigma.dtype))
        w = torch.linalg.solve_triangular(L, terms.z.reshape(N, -1)[:, keep, None], upper=False)[..., 0]  # (N, P)
        kernel = pose_kernel(r[:, :, None, :], r_past[None], self.calibration.of(kind).lengthscale, self.symmetry)  # (G, N, T)
        cross = share * kernel[..., None, :, None] * C[:, None, :]  # (G, N, 7, T, 7)
        cross = cross.reshape(G, N, NUM_CONTINUOUS, -1)[..., keep]  # (G, N, 7, P)
        A = torch.linalg.solve_triangular(L[None], cross.transpose(-1, -2), upper=False)  # (G, N, P, 7)
        mean = (A * w[None, :, :, None]).sum(-2)
        return mean, C - A.transpose(-1, -2) @ A


def likelihood_for(models) -> GraspLikelihood:
    """The likelihood of one object's learned models read with the calibration record beside
    their checkpoint (``<dir>/likelihood.json``, written by the recipe); the default one (no shared
    error, rate 1) where there is none. A record fitted for another checkpoint is refused."""
    directory = getattr(models, "directory", None)
    path = None if directory is None else Path(directory) / CALIBRATION_FILE
    if path is None or not path.is_file():
        return GraspLikelihood(models)
    calibration = Calibration.load(path)
    sha = getattr(models, "metadata", {}).get("checkpoint_sha256")
    if calibration.checkpoint_sha256 is not None and sha is not None and calibration.checkpoint_sha256 != sha:
        raise ValueError(f"{path} was fitted for another checkpoint than {Path(directory) / 'models.pt'} (sha256 differs); "
                         f"rebuild both with `probgrasp build-models`")
    return GraspLikelihood(models, calibration)


@dataclass
class NextAttempt:
    """The predictive of one more attempt of one grasp type at ``G`` candidates and ``N``
    particles: ``pred (G, N)``, the warped residuals' conditional ``mean (G, N, 7)`` and ``cov
    (G, N, 7, 7)`` given the earlier attempts (``mean`` ``None`` and ``cov`` the readings' own
    ``(7, 7)`` correlation where no earlier attempt shares its errors), and the type's ``rate``."""

    pred: Prediction
    mean: torch.Tensor | None
    cov: torch.Tensor
    rate: float

    @property
    def num_grasps(self) -> int:
        return self.pred.batch_shape[0]

    def _conditioned(self) -> bool:
        return self.mean is not None

    def rows(self, index) -> "NextAttempt":
        """The candidates ``index`` (a slice or indices) alone."""
        if not self._conditioned():
            return NextAttempt(self.pred.map(lambda t: t[index]), None, self.cov, self.rate)
        return NextAttempt(self.pred.map(lambda t: t[index]), self.mean[index], self.cov[index], self.rate)

    def to(self, dtype: torch.dtype) -> "NextAttempt":
        return NextAttempt(self.pred.to(dtype), None if self.mean is None else self.mean.to(dtype), self.cov.to(dtype), self.rate)

    def log_prob(self, readings: Readings, include_stable: bool = True, tempered: bool = True) -> torch.Tensor:
        """``(G, K, N)``: ``log p(readings_gk | earlier attempts, O_n)`` of readings ``(G, K)`` under every
        particle (times the rate if ``tempered``)."""
        pred = self.pred.map(lambda t: t[:, None])
        terms = attempt_terms(pred, readings.map(lambda t: t[:, :, None]), include_stable)  # z (G, K, N, 7)
        present = terms.present[:, :, 0]  # (G, K, 7)
        x = torch.where(present[:, :, None], terms.z - (0.0 if self.mean is None else self.mean[:, None].to(terms.z.dtype)), 0.0)
        gauss = grouped_gaussian_log_prob(x, self.cov, present)
        out = terms.discrete + terms.jacobian + gauss
        return out * self.rate if tempered else out

    @property
    def stable_prob(self) -> torch.Tensor:
        """``(G, N)``: the shake test's probability of holding at every candidate and particle."""
        return self.pred.stable_prob

    def sample(self, particle_index: torch.Tensor, seed: int, dtype: torch.dtype = torch.float64) -> Readings:
        """Readings ``(G, K)`` drawn at the particles ``particle_index`` (``(K,)`` for every
        candidate, or ``(G, K)``), with random numbers seeded by ``seed`` alone and shared by every
        candidate (common random numbers: candidates' expected values are comparable with little
        noise, and a candidate's readings do not depend on which others are scored beside it).
        They are drawn in float64 whatever ``dtype``: the same seed gives the same readings."""
        noise = standard_noise((particle_index.shape[-1],), self.pred.params.to(torch.float64), torch.Generator().manual_seed(seed + 1))
        return self.sample_with(particle_index, {k: v.to(dtype) for k, v in noise.items()})

    def sample_with(self, particle_index: torch.Tensor, noise: dict[str, torch.Tensor]) -> Readings:
        """``sample`` with the given random numbers (``standard_noise((K,), ...)``)."""
        G = self.num_grasps
        index = particle_index.expand(G, particle_index.shape[-1])
        rows = torch.arange(G)[:, None]
        pred = self.pred.map(lambda t: t[rows, index])  # (G, K)
        eye = torch.eye(NUM_CONTINUOUS, dtype=self.cov.dtype)
        if not self._conditioned():
            z = (torch.linalg.cholesky(self.cov + 1e-9 * eye) @ noise["normal"].to(self.cov.dtype)[..., None])[..., 0].expand(pred.batch_shape + (NUM_CONTINUOUS,))
        else:
            L = torch.linalg.cholesky(self.cov[rows, index] + 1e-9 * eye)
            z = self.mean[rows, index] + (L @ noise["normal"].to(L.dtype)[..., None])[..., 0]
        return sample_readings(pred, z, noise)


@dataclass
class NextAttempts:
    """``next_attempt``'s result over every candidate type: ``parts`` lists ``(index (G_t,),
    NextAttempt)``, ``index`` the candidates of that type."""

    parts: list[tuple[torch.Tensor, NextAttempt]]
    num_grasps: int

    def scatter(self, fn) -> torch.Tensor:
        """``(G,)`` from ``fn(NextAttempt) -> (G_t,)`` per type, in candidate order."""
        out = torch.empty(self.num_grasps, dtype=torch.float64)
        for index, part in self.parts:
            out[index] = fn(part).to(torch.float64)
        return out

    def scatter_rows(self, fn, num_particles: int) -> torch.Tensor:
        """``(G, N)`` from ``fn(NextAttempt) -> (G_t, N)`` per type, in candidate order."""
        out = torch.empty(self.num_grasps, num_particles, dtype=torch.float64)
        for index, part in self.parts:
            out[index] = fn(part).to(torch.float64)
        return out
