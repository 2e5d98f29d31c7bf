"""The particle posterior against a brute-force grid posterior from the same Pyro model.

    python -m experiments.belief_accuracy --out logs/belief_accuracy [--particles 100,300,1000,3000,10000]

Cases (shipped models, readings simulated in ``GraspWorld`` at a true pose):

* ``gaussian``: box, large-uncertainty prior, true pose drawn from it;
* ``bimodal``: box, two-component mixture prior with modes 6 cm apart, true pose at one of
  them: the belief must pick that mode, not average the two;
* ``cylinder``: the cylinder, whose orientation is unobservable: theta must stay spread.

Attempt ``t`` is a side grasp centred on the prior's mean, approaching from ``psi = t * pi/3``
(the same grasps for every method, so that only inference differs). After 1 to
``--attempts`` attempts the particle belief (SMC with MH rejuvenation, or plain importance
sampling from the prior when rejuvenation is off) is compared with the grid posterior: error of
the mean (mm, degrees), relative covariance error, and total variation between the marginal
histograms (mean over x, y, theta; 16 bins each over the grid's extent, aligned with the grid). The grid is refined
once around the coarse grid's mass. Writes ``OUT/belief_accuracy.json`` (a ``rows`` list) and
``OUT/belief_accuracy.png``.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np
import torch

from experiments._args import choice_list, output_dir, positive_int, positive_int_list, seed
from probgrasp import model as gm
from probgrasp.belief import BeliefConfig, ParticleBelief
from probgrasp.inference.summaries import weighted_moments
from probgrasp.gp.checkpoint import load_models
from probgrasp.likelihood import likelihood_for
from probgrasp.gp.prediction import Readings
from probgrasp.io import write_json
from probgrasp.pose import Grasp, Pose2D, wrap_angle
from probgrasp.priors import LARGE_KAPPA, LARGE_SIGMA_XY, large_uncertainty, mixture_prior

GRID_FINE = 48  # fine-grid points per axis
BINS = 16  # marginal histogram bins: 3 fine-grid points each
CHUNK = 20000


CASES = ("gaussian", "bimodal", "cylinder")


def case_setup(case: str, rng: np.random.Generator):
    """``(object, prior, true_pose, prior_mean)`` of a case."""
    if case == "gaussian":
        prior = large_uncertainty()
        truth = (rng.normal(0, LARGE_SIGMA_XY), rng.normal(0, LARGE_SIGMA_XY), float(wrap_angle(torch.tensor(rng.vonmises(0, LARGE_KAPPA)))))
        return "box", prior, truth, (0.0, 0.0, 0.0)
    if case == "bimodal":
        prior = mixture_prior(means=[(-0.03, 0.0, 0.0), (0.03, 0.0, 0.0)], sigma_xy=0.008, kappa=20.0)
        return "box", prior, (0.03, 0.0, 0.0), (0.0, 0.0, 0.0)
    if case == "cylinder":
        prior = large_uncertainty()
        truth = (rng.normal(0, LARGE_SIGMA_XY), rng.normal(0, LARGE_SIGMA_XY), float(rng.uniform(-math.pi, math.pi)))
        return "cylinder", prior, truth, (0.0, 0.0, 0.0)
    raise ValueError(f"unknown case {case!r}; known: {', '.join(CASES)}")


def simulate_attempts(object_name: str, truth, prior_mean, num_attempts: int) -> list:
    from probgrasp.sim import GraspWorld

    attempts = []
    with GraspWorld(object_name) as world:
        for t in range(num_attempts):
            grasp = Grasp(prior_mean[0], prior_mean[1], t * math.pi / 3)
            attempts.append((grasp, Readings.from_result(world.execute(grasp, Pose2D(*truth)))))
    return attempts


def _grid(bounds: np.ndarray, n: tuple[int, int, int]) -> dict[str, torch.Tensor]:
    axes = [torch.linspace(lo, hi, k, dtype=torch.float64) for (lo, hi), k in zip(bounds, n)]
    X, Y, T = torch.meshgrid(*axes, indexing="ij")
    return {"x": X.reshape(-1), "y": Y.reshape(-1), "theta": T.reshape(-1)}


def grid_log_posterior(prior, models, attempts, grid: dict, extras: dict | None = None) -> torch.Tensor:
    """``log p(O | attempts)`` (unnormalised) on grid points, in chunks; a mixture prior's
    component is summed out exactly."""
    n = grid["x"].shape[0]
    out = torch.empty(n, dtype=torch.float64)
    for start in range(0, n, CHUNK):
        part = {k: v[start:start + CHUNK] for k, v in grid.items()}
        if extras:
            terms = [gm.log_joint(prior, models, attempts, part | {name: torch.full_like(part["x"], value, dtype=torch.long)})
                     for name, values in extras.items() for value in values]
            out[start:start + CHUNK] = torch.logsumexp(torch.stack(terms), 0)
        else:
            out[start:start + CHUNK] = gm.log_joint(prior, models, attempts, part)
    return out


def grid_posterior(prior, models, attempts, extras=None):
    """Two-stage grid: coarse over +-0.1 m and the full circle, then fine around the mass."""
    theta_full = (-math.pi, math.pi * (1 - 2 / GRID_FINE))
    coarse_bounds = np.array([(-0.1, 0.1), (-0.1, 0.1), theta_full])
    coarse = _grid(coarse_bounds, (41, 41, 48))
    w = torch.softmax(grid_log_posterior(prior, models, attempts, coarse, extras), 0)
    keep = w > 1e-5 * w.max()
    step = (coarse_bounds[:, 1] - coarse_bounds[:, 0]) / np.array([40, 40, 47])
    bounds = np.array([[float(coarse[k][keep].min()) - step[i], float(coarse[k][keep].max()) + step[i]] for i, k in enumerate(("x", "y"))])
    span_theta = float(coarse["theta"][keep].max() - coarse["theta"][keep].min())
    theta_bounds = theta_full if span_theta > math.pi else (float(coarse["theta"][keep].min()) - step[2], float(coarse["theta"][keep].max()) + step[2])
    fine_bounds = np.vstack([bounds, theta_bounds])
    fine = _grid(fine_bounds, (GRID_FINE,) * 3)
    log_p = grid_log_posterior(prior, models, attempts, fine, extras)
    return fine, torch.softmax(log_p, 0), fine_bounds


def marginal_hist(values: torch.Tensor, w: torch.Tensor, lo: float, hi: float, periodic: bool) -> torch.Tensor:
    """Weighted histogram on ``BINS`` bins whose edges fall midway between grid points, so that
    each bin holds exactly ``GRID_FINE / BINS`` grid points (misaligned bins would give the grid
    histogram a spurious ripple). A periodic axis wraps into ``[lo - step/2, lo - step/2 + 2 pi)``."""
    step = (hi - lo) / (GRID_FINE - 1)
    start = lo - step / 2
    if periodic:
        values = start + torch.remainder(values - start, 2 * math.pi)
    width = step * GRID_FINE / BINS
    index = torch.floor((values.contiguous() - start) / width).long().clamp(0, BINS - 1)
    return torch.zeros(BINS, dtype=torch.float64).index_add_(0, index, w)


def compare(belief: ParticleBelief, grid: dict, grid_w: torch.Tensor, bounds: np.ndarray) -> dict:
    grid_poses = torch.stack([grid["x"], grid["y"], grid["theta"]], -1)
    gm_, gc = weighted_moments(grid_poses, grid_w)
    pm, pc = weighted_moments(belief.poses, belief.weights)
    tvs = []
    for k in range(3):
        lo, hi = bounds[k]
        periodic = k == 2 and hi - lo > 1.9 * math.pi
        tvs.append(float(0.5 * (marginal_hist(belief.poses[:, k], belief.weights, lo, hi, periodic)
                                - marginal_hist(grid_poses[:, k], grid_w, lo, hi, periodic)).abs().sum()))
    return {
        "mean_error_mm": float(1000 * (pm[:2] - gm_[:2]).norm()),
        "mean_error_deg": float(abs(math.degrees(wrap_angle(pm[2] - gm_[2])))),
        "covariance_error": float((pc - gc).norm() / gc.norm()),
        "tv_distance": float(np.mean(tvs)),
        "tv_x": tvs[0], "tv_y": tvs[1], "tv_theta": tvs[2],
        "grid_mean": gm_.tolist(), "particle_mean": pm.tolist(),
        "grid_theta_std": float(math.sqrt(gc[2, 2])), "particle_theta_std": float(math.sqrt(pc[2, 2])),
        "ess": belief.ess,
    }


def variants(mcmc_steps: int, bridging: bool) -> list[tuple[str, BeliefConfig]]:
    """The beliefs compared with the grid: SMC with MH rejuvenation, importance sampling alone,
    and with ``bridging`` SMC+MH whose updates are taken in likelihood powers."""
    out = [("SMC+MH", BeliefConfig(mcmc_steps=mcmc_steps, bridging=False)), ("IS only", BeliefConfig(ess_threshold=0.0, bridging=False))]
    return out + ([("SMC+MH, bridged", BeliefConfig(mcmc_steps=mcmc_steps, bridging=True))] if bridging else [])


def run_case(case: str, particle_counts: list[int], max_attempts: int, repeats: int, seed: int, mcmc_steps: int = BeliefConfig.mcmc_steps,
             bridging: bool = False) -> list[dict]:
    rng = np.random.default_rng(seed)
    object_name, prior, truth, prior_mean = case_setup(case, rng)
    models = likelihood_for(load_models(object_name))  # the Pyro model's and the belief's likelihood
    attempts = simulate_attempts(object_name, truth, prior_mean, max_attempts)
    extras = {"component": [0, 1]} if case == "bimodal" else None
    rows = []
    for t in range(1, max_attempts + 1):
        grid, grid_w, bounds = grid_posterior(prior, models, attempts[:t], extras)
        for n in particle_counts:
            for label, config in variants(mcmc_steps, bridging):
                rejuvenation = config.ess_threshold > 0
                results = []
                for r in range(repeats):
                    belief = ParticleBelief.from_prior(prior, n, seed=seed + 1000 * r + n, models=models, config=config)
                    start = time.perf_counter()
                    for grasp, readings in attempts[:t]:
                        belief.update(grasp, readings)
                    elapsed = time.perf_counter() - start
                    results.append(compare(belief, grid, grid_w, bounds) | {"update_s": elapsed / t})
                row = {"case": case, "object": object_name, "num_particles": n, "rejuvenation": rejuvenation, "belief": label,
                       "bridging": config.bridging, "attempts": t,
                       "mcmc_steps": mcmc_steps if rejuvenation else 0,
                       "repeats": repeats, "true_pose": list(truth)}
                for key in results[0]:
                    if isinstance(results[0][key], float):
                        row[key] = float(np.mean([res[key] for res in results]))
                row["grid_mean"] = results[0]["grid_mean"]
                if case == "bimodal":
                    row["grid_mass_at_true_mode"] = float(grid_w[grid["x"] > 0].sum())
                rows.append(row)
                print(f"{case:8s} T={t} N={n:5d} {label:15s} mean err {row['mean_error_mm']:5.2f} mm "
                      f"{row['mean_error_deg']:5.2f} deg  TV {row['tv_distance']:.3f}  {row['update_s'] * 1000:6.1f} ms/update", flush=True)
    return rows


def row_label(row: dict) -> str:
    """The belief a row measured (rows of earlier runs carry ``rejuvenation`` alone)."""
    return row.get("belief") or ("SMC+MH" if row["rejuvenation"] else "IS only")


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = sorted({r["case"] for r in rows})
    fig, axes = plt.subplots(2, len(cases), figsize=(4.5 * len(cases), 7), squeeze=False)
    for j, case in enumerate(cases):
        for belief, style in (("SMC+MH", "-"), ("IS only", "--"), ("SMC+MH, bridged", ":")):
            for t in sorted({r["attempts"] for r in rows}):
                sel = sorted((r for r in rows if r["case"] == case and row_label(r) == belief and r["attempts"] == t),
                             key=lambda r: r["num_particles"])
                if not sel:
                    continue
                label = f"{t} attempt{'s' * (t > 1)}, {belief}"
                axes[0, j].plot([r["num_particles"] for r in sel], [r["tv_distance"] for r in sel], style, marker="o", label=label)
                axes[1, j].plot([r["num_particles"] for r in sel], [r["mean_error_mm"] for r in sel], style, marker="o", label=label)
        axes[0, j].set_title(f"{case}: TV to grid posterior")
        axes[1, j].set_title(f"{case}: mean error (mm)")
        for ax in axes[:, j]:
            ax.set_xscale("log")
            ax.set_xlabel("particles")
            ax.grid(alpha=0.3)
        axes[0, j].axhline(0.1, color="k", lw=0.8, ls=":")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=output_dir, required=True)
    parser.add_argument("--cases", type=choice_list(CASES), default=list(CASES))
    parser.add_argument("--particles", type=positive_int_list, default=[100, 300, 1000, 3000, 10000])
    parser.add_argument("--attempts", type=positive_int, default=3)
    parser.add_argument("--repeats", type=positive_int, default=3)
    parser.add_argument("--seed", type=seed, default=0)
    parser.add_argument("--mcmc-steps", type=positive_int, default=BeliefConfig.mcmc_steps,
                        help="MH moves per rejuvenation (to measure what fewer would cost against the grid)")
    parser.add_argument("--bridging", action="store_true", help="also measure SMC+MH with bridged updates (BeliefConfig.bridging)")
    args = parser.parse_args(argv)
    counts = args.particles
    rows = []
    for case in args.cases:
        rows += run_case(case, counts, args.attempts, args.repeats, args.seed, args.mcmc_steps, args.bridging)
    report = {"config": vars(args) | {"out": str(args.out)}, "rows": rows}
    path = write_json(args.out / "belief_accuracy.json", report)
    plot(rows, args.out / "belief_accuracy.png")
    print(f"wrote {path}")
    return report


if __name__ == "__main__":
    main()
