"""How much of the learned likelihood to believe: the sandwich-matched learning rate.

The sensor model scores an attempt's readings as if, given the pose, the errors of its GPs were
the whole story. On grasps it never saw they are not: the GP means of different readings err
together where the simulator's response has a feature they smooth over, so a posterior built
from the full likelihood is narrower than the spread of the truth about it (the calibration
against the simulator shows it: `experiments.calibration`).

The generalised-Bayes remedy for a misspecified likelihood is a power ``p(z | r)^w``, with the
learning rate ``w`` set so that the posterior's curvature matches the sampling variability of
the score (Pauli, Racugno and Ventura 2011; Lyddon, Holmes and Walker 2019):

    w = p / tr(H^-1 J),   H = E[-d^2 l / dr^2],   J = E[dl/dr dl/dr'],

the expectations over simulated grasps the models were not fitted on (the held-out split), the
derivatives with respect to the ``p`` identifiable axes of the relative pose (``x, y, theta``;
``x, y`` for an object of full rotational symmetry), by central differences. For a correct
model ``J = H`` (the information identity) and ``w = 1``; readings that err together make
``J > H`` and ``w < 1``. It is estimated once per grasp type from data, never from a study or
the calibration experiment, and stored with the models (``SensorParams.temperature``), clamped
at 1 unless asked (``max_rate``: the shipped cylinder's side touches within the knee, whose
sandwich says the model is under-confident there). The
density stays the density (held-out NLPD, simulated readings); the belief's update and the
planners' simulated updates use its power (``probgrasp.sensing.learning_rate``).

With a knee (``estimate_far_temperature``) the rate is estimated twice, on the held-out touches
whose likelihood peaks beyond the knee (optionally once per outcome of the shake test) and on the
rest: the belief's update reads an attempt with
the rate of its readings' peak (``probgrasp.model.attempt_rate``); the planners' simulated
updates keep the rest's (a peak per simulated reading would cost a search each).
"""

from __future__ import annotations

import itertools
import math

import torch

from probgrasp import sensing
from probgrasp.gp.dataset import GraspDataset
from probgrasp.gp.prediction import OffsetPrediction, shifted_poses

STEPS = (1e-3, 1e-3, 1e-2)  # m, m, rad: central-difference steps of the relative pose
MIN_TEMPERATURE, MAX_TEMPERATURE = 0.05, 1.0


def score_and_curvature(log_lik, r: torch.Tensor, axes: tuple[int, ...]) -> tuple[torch.Tensor, torch.Tensor]:
    """Central differences of ``log_lik(r (S, n, 3)) -> (S, m)`` at ``r (n, 3)`` along ``axes``:
    the gradient ``(m, p)`` and the Hessian ``(m, p, p)`` of each of the ``m`` columns (``m = n``
    for one log-likelihood per grasp, a multiple of it for several side by side), from one
    batched call on the ``1 + 2p + 2p(p - 1)`` shifted poses."""
    p = len(axes)
    h = torch.tensor([STEPS[a] for a in axes], dtype=r.dtype)
    shifts = [torch.zeros(p, dtype=r.dtype)]
    for i in range(p):
        for sign in (1.0, -1.0):
            e = torch.zeros(p, dtype=r.dtype)
            e[i] = sign
            shifts.append(e)
    pairs = list(itertools.combinations(range(p), 2))
    for i, j in pairs:
        for si, sj in itertools.product((1.0, -1.0), repeat=2):
            e = torch.zeros(p, dtype=r.dtype)
            e[i], e[j] = si, sj
            shifts.append(e)
    shifts = torch.stack(shifts)  # (S, p)
    moved = r[None].repeat(len(shifts), 1, 1)
    moved[..., list(axes)] += (shifts * h)[:, None, :]
    values = log_lik(moved)  # (S, n)
    centre = values[0]
    plus, minus = values[1:1 + 2 * p:2], values[2:2 + 2 * p:2]  # (p, n)
    grad = ((plus - minus) / (2 * h[:, None])).T
    hess = torch.diag_embed(((plus - 2 * centre + minus) / (h[:, None] ** 2)).T)
    corners = values[1 + 2 * p:].reshape(len(pairs), 4, values.shape[1])  # (++, +-, -+, --) per pair
    for k, (i, j) in enumerate(pairs):
        mixed = (corners[k, 0] - corners[k, 1] - corners[k, 2] + corners[k, 3]) / (4 * h[i] * h[j])
        hess[:, i, j] = hess[:, j, i] = mixed
    return grad, hess


def sandwich_temperature(grad: torch.Tensor, hess: torch.Tensor, max_rate: float = MAX_TEMPERATURE) -> dict:
    """``w = p / tr(H^-1 J)`` from per-grasp scores ``grad (n, p)`` and Hessians ``hess (n, p, p)``
    of the log-likelihood, clamped to ``[MIN_TEMPERATURE, max_rate]`` (by default the model is not
    sharpened beyond its own likelihood; ``max_rate=math.inf`` lets a likelihood flatter than its
    scores' spread be sharpened). Returns the rate and both matrices."""
    H, J, w = _sandwich(grad, hess)
    w = float(w)
    return {"temperature": min(max(w, MIN_TEMPERATURE), max_rate), "unclamped": w, "H": H.tolist(), "J": J.tolist()}


def sandwich_interval(grad: torch.Tensor, hess: torch.Tensor, draws: int = 2000, seed: int = 0) -> list[float]:
    """A 95% bootstrap interval of the unclamped ``w = p / tr(H^-1 J)`` of ``grad (n, p)`` and
    ``hess (n, p, p)``: the grasps resampled with replacement ``draws`` times (seeded), each
    resample's ``H`` and ``J`` by ``torch`` in one batch. Whether a rate above 1 is the data's
    or the draw's."""
    n = grad.shape[0]
    idx = torch.randint(n, (draws, n), generator=torch.Generator().manual_seed(seed))
    w = _sandwich(grad[idx], hess[idx])[2]  # (draws,)
    return torch.quantile(w, torch.tensor([0.025, 0.975], dtype=w.dtype)).tolist()


def _sandwich(grad: torch.Tensor, hess: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``H (..., p, p)``, ``J (..., p, p)`` and the unclamped ``w = p / tr(H^-1 J)`` (``(...)``;
    ``MIN_TEMPERATURE`` where the trace is not positive) of ``grad (..., n, p)`` and
    ``hess (..., n, p, p)``, averaged over the grasps ``n``."""
    H = -hess.mean(-3)
    J = (grad[..., :, None] * grad[..., None, :]).mean(-3)
    ratio = torch.linalg.solve(H, J).diagonal(dim1=-2, dim2=-1).sum(-1)
    w = torch.where(ratio > 0, grad.shape[-1] / ratio, torch.full_like(ratio, MIN_TEMPERATURE))
    return H, J, w


def site_log_liks(models, readings, symmetry: int, offset_scale: torch.Tensor | None = None, offset_knee: float | None = None):
    """``log_lik(r (S, n, 3)) -> {site: (S, n)}``: each site's log-density of ``readings`` (batch
    ``(n,)``) at relative poses ``r``, through the GPyTorch model call in float64 (finite
    differences need the precision), and their sum under ``"all"``. With the pose offset of
    ``models.params`` (or ``offset_scale`` and ``offset_knee``, to try another), the mixture
    over its shifts."""
    import dataclasses

    from probgrasp.gp.models import features

    params = models.params
    if offset_scale is not None:
        knee = None if offset_knee is None else torch.tensor(float(offset_knee), dtype=torch.float64)
        params = dataclasses.replace(params, offset_scale=offset_scale, offset_knee=knee)

    def log_lik(moved: torch.Tensor) -> dict:
        shifted = shifted_poses(moved, params)
        at = moved if shifted is None else shifted[0]  # (S, n[, Q], 3)
        flat = features(at.reshape(-1, 3), symmetry)
        pred = models.predict_with_model(flat).map(lambda t: t.reshape(at.shape[:-1] + t.shape[1:]))
        if shifted is not None:
            pred = OffsetPrediction(dataclasses.replace(pred, params=params), shifted[1])
        parts = sensing.site_log_probs(pred, readings.map(lambda t: t[None]))
        return {**parts, "all": sum(parts.values())}

    return log_lik


def _axes(models) -> tuple[int, ...]:
    return (0, 1) if models.symmetry == 0 else (0, 1, 2)


def estimate_temperature(models, data: GraspDataset, unclamped: bool = False) -> dict:
    """The learning rate of one grasp type's ``models`` (``GraspTypeModels``) on held-out
    ``data``: the full likelihood of each grasp's readings (joints, pads, approach, shake);
    ``unclamped``: above 1 where the sandwich says so (``sandwich_temperature``)."""
    axes = _axes(models)
    log_lik = site_log_liks(models, data.readings(), models.symmetry)
    grad, hess = score_and_curvature(lambda r: log_lik(r)["all"], torch.as_tensor(data.relative, dtype=torch.float64), axes)
    return {**sandwich_temperature(grad, hess, math.inf if unclamped else MAX_TEMPERATURE), "unclamped_ci95": sandwich_interval(grad, hess),
            "grasps": len(data), "axes": ["x", "y", "theta"][:len(axes)]}


MIN_FAR_GRASPS = 30  # held-out touches beyond the knee that a far rate is estimated on, at least


def estimate_far_temperature(models, data: GraspDataset, peaks: torch.Tensor, knee: float, by_outcome: bool = False,
                             unclamped_near: bool = False) -> dict:
    """The two learning rates of one grasp type's ``models`` with a knee
    (``SensorParams.temperature_far``): on held-out ``data``, the sandwich of the touches whose
    likelihood peaks at least ``knee`` metres from the hand's centre (``peaks (n, 3)``, each
    grasp's ``r_hat``; rows of misses are ignored), ``temperature_far``, and of the other grasps
    (the nearer touches and the misses), ``temperature``. Where the models are fitted densely (the
    centre) their readings' errors are nearly independent and the rate near 1; off it they err
    together. With ``by_outcome`` the far touches' rate is estimated per outcome instead
    (``temperature_far``: ``[failed, held]``, ``STRETCH_OUTCOMES``; the shake outcome is a
    reading, so the rate stays a function of the readings), an outcome with fewer than
    ``MIN_FAR_GRASPS`` such touches taking their pooled rate (``temperature_far_pooled``).
    ``unclamped_near``: the other grasps' rate may exceed 1 (``sandwich_temperature``). Raises
    ``ValueError`` with fewer than ``MIN_FAR_GRASPS`` touches beyond the knee."""
    axes = _axes(models)
    log_lik = site_log_liks(models, data.readings(), models.symmetry)
    grad, hess = score_and_curvature(lambda r: log_lik(r)["all"], torch.as_tensor(data.relative, dtype=torch.float64), axes)
    touched = torch.as_tensor(data.pads).bool().any(1)
    far = touched & (peaks[:, :2].norm(dim=1) >= knee)
    if int(far.sum()) < MIN_FAR_GRASPS:
        raise ValueError(f"{int(far.sum())} held-out touches peak {knee} m or more from the centre; a far rate needs {MIN_FAR_GRASPS}")
    near_rate = sandwich_temperature(grad[~far], hess[~far], math.inf if unclamped_near else MAX_TEMPERATURE)
    far_rate = sandwich_temperature(grad[far], hess[far])
    report = {"temperature": near_rate["temperature"], "unclamped": near_rate["unclamped"], "temperature_far": far_rate["temperature"],
              "unclamped_far": far_rate["unclamped"], "unclamped_ci95": sandwich_interval(grad[~far], hess[~far]),
              "unclamped_far_ci95": sandwich_interval(grad[far], hess[far]), "knee_m": float(knee), "grasps": len(data), "far_grasps": int(far.sum()),
              "axes": ["x", "y", "theta"][:len(axes)]}
    if by_outcome:
        held = torch.as_tensor(data.stable) > 0.5
        cells = [far & (held == outcome) for outcome in (False, True)]  # STRETCH_OUTCOMES: failed, held
        rates = [sandwich_temperature(grad[c], hess[c]) if int(c.sum()) >= MIN_FAR_GRASPS else far_rate for c in cells]
        report.update(temperature_far=[r["temperature"] for r in rates], unclamped_far=[r["unclamped"] for r in rates],
                      temperature_far_pooled=far_rate["temperature"], unclamped_far_pooled=far_rate["unclamped"],
                      far_grasps_by_outcome=[int(c.sum()) for c in cells])
    return report


def site_scores(models, data: GraspDataset, sites: tuple[str, ...]) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-grasp scores ``(len(sites), n, p)`` and Hessians ``(len(sites), n, p, p)`` of each of
    ``sites`` (names of ``site_log_liks``) on ``data`` (``site_scores_at`` its poses and readings)."""
    return site_scores_at(models, torch.as_tensor(data.relative, dtype=torch.float64), data.readings(), sites)


def site_scores_at(models, relative: torch.Tensor, readings, sites: tuple[str, ...]) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-attempt scores ``(len(sites), n, p)`` and Hessians ``(len(sites), n, p, p)`` of each of
    ``sites`` (names of ``site_log_liks``) for ``readings`` (batch ``(n,)``) at ``relative (n, 3)``:
    one prediction per shifted pose set for all of them (the sites side by side as columns of
    ``score_and_curvature``)."""
    axes = _axes(models)
    log_lik = site_log_liks(models, readings, models.symmetry)

    def stacked(moved: torch.Tensor) -> torch.Tensor:
        parts = log_lik(moved)
        return torch.cat([parts[site] for site in sites], dim=1)  # (S, sites * n)

    grad, hess = score_and_curvature(stacked, relative, axes)
    p = len(axes)
    return grad.reshape(len(sites), len(relative), p), hess.reshape(len(sites), len(relative), p, p)


def site_temperatures(models, data: GraspDataset) -> dict[str, float]:
    """The learning rate each site of an attempt would get from its own sandwich on held-out
    ``data`` (``p / tr(H_s^-1 J_s)``, clamped as ``sandwich_temperature``): what tempering by site
    rather than by grasp type would use (not what updates use: ``SensorParams.temperature``)."""
    grad, hess = site_scores(models, data, sensing.SITES)
    return {site: sandwich_temperature(grad[i], hess[i])["temperature"] for i, site in enumerate(sensing.SITES)}


def sandwich_by_site(models, data: GraspDataset) -> dict:
    """Where the likelihood overstates what it knows, axis by axis: for each site and for all
    together, ``J_aa / H_aa`` per axis ``a`` of the relative pose (1 for a correct model; above 1
    the site claims more than the data back along that axis), and per axis the correlation of
    the approach site's score with the fingers' (positive: they err together, so a rate per
    site cannot take the place of one along the axis), and each site's share of the curvature
    (a ratio where a site's share is tiny is mostly noise). ``data``: held-out grasps."""
    names = sensing.SITES + ("all",)
    grad, hess = site_scores(models, data, names)
    H, J = -hess.mean(1).diagonal(dim1=-2, dim2=-1), (grad * grad).mean(1)  # (sites, p)
    out = {"grasps": len(data), "axes": ["x", "y", "theta"][:len(_axes(models))], "ratio": dict(zip(names, (J / H).tolist())),
           "information_share": dict(zip(names, (H / H[-1]).tolist()))}  # a site's curvature over all sites' together, per axis
    a, f = grad[0], grad[1]
    out["approach_fingers_score_correlation"] = ((a * f).mean(0) / ((a * a).mean(0) * (f * f).mean(0)).sqrt()).tolist()
    return out
