"""Is it the particles or the likelihood? A calibration run's first attempts, recomputed.

    python -m experiments.calibration_by_is --runs logs/calibration/calibration.json --out logs/calibration_by_is

For every run of a ``experiments.calibration`` JSON (which records each attempt's grasp and
readings), the posterior after the first attempt is recomputed by importance sampling from the
prior with ``--particles`` draws (a cloud of its own per run), on the run's own grasp and readings, with three likelihoods:
untempered, with the shipped learning rate (what the belief uses), and with a rate per site
(each of the approach stop, the fingers with the palm pad, and the shake outcome tempered by its
own sandwich on the held-out split: ``probgrasp.gp.tempering.site_temperatures``), each read at
the poses the belief reads it at (stretched where the models have a stretch). Per object
and axis it reports the coverage of the 50% and 90% central intervals (95% Wilson intervals)
beside the belief's own from the run. Importance sampling agreeing with the belief says the
particles are not at fault; a rate that leaves the coverage where it was says the likelihood's
scale is not either. The smallest effective sample size over the runs is reported beside them.
Runs made with ``--ablate`` are refused (their beliefs used other models). With
``--every-attempt`` the posterior after every attempt is recomputed as well, with the shipped
likelihood alone (with few effective samples after several attempts: their smallest and median
are reported). ``--objects`` keeps those objects' runs; ``--models-dir DIR`` reads ``DIR/<object>/models.pt``. Writes ``OUT/calibration_by_is.json``
and prints the coverages.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from experiments._args import choice_list, output_dir, positive_int
from experiments.calibration import checkpoints_for, recorded_runs
from probgrasp.io import write_json

VARIANTS = ("untempered", "shipped", "per_site")


def site_rates(models, approach: str, directory: Path) -> dict[str, float]:
    from experiments.sandwich_sites import held_out
    from probgrasp.gp.tempering import site_temperatures

    k = list(models.types).index(approach)
    return site_temperatures(models.types[approach], held_out(models, approach, k, directory))


def first_attempt_pits(runs: list[dict], obj: str, path: Path, num_particles: int, seed: int) -> dict:
    """``{variant: [pit dict per run]}`` and the rates used, for ``obj``'s runs under the
    checkpoint at ``path``."""
    import torch

    from experiments.calibration import pit, recorded_attempt
    from probgrasp import model as gm
    from probgrasp import sensing
    from probgrasp.belief import ParticleBelief
    from probgrasp.gp.checkpoint import load_models
    from probgrasp.pose import Pose2D
    from probgrasp.priors import get_prior

    models = load_models(path, expected_object=obj)
    out = {v: [] for v in VARIANTS}
    ess = {v: [] for v in VARIANTS}
    rates = {}
    for i, r in enumerate(runs):
        prior = get_prior(r["uncertainty"])
        drawn = gm.sample_prior(prior, num_particles, seed=seed + i)  # a cloud of its own per run: errors not shared
        poses = torch.stack([drawn[k] for k in ("x", "y", "theta")], -1)
        grasp, z = recorded_attempt(r["attempts_log"][0])
        relative = gm.likelihood_poses(models, grasp.approach, (grasp, z), Pose2D.from_tensor(poses))  # stretched as the belief's
        pred = gm.predict_for_likelihood(models, relative, grasp.approach, gm.LIKELIHOOD_HEADS)
        terms = sensing.site_log_probs(pred, z)
        if grasp.approach not in rates:
            rates[grasp.approach] = {"shipped": float(sensing.learning_rate(pred.params)), "per_site": site_rates(models, grasp.approach, path.parent)}
            if pred.params.temperature_far is not None:  # the touches peaking beyond the knee count with it instead (model.attempt_rate)
                rates[grasp.approach]["far"] = {"rate": pred.params.temperature_far.tolist(), "knee_m": float(pred.params.temperature_knee)}
        shipped = float(gm.attempt_rate(models, grasp.approach, z, pred.params))  # the type's, or its far rate (SensorParams.temperature_far)
        weights = {"untempered": {s: 1.0 for s in terms}, "shipped": {s: shipped for s in terms},
                   "per_site": rates[grasp.approach]["per_site"]}
        for variant in VARIANTS:
            log_w = sum(weights[variant][s] * terms[s] for s in terms)
            belief = ParticleBelief(prior, models, drawn, log_w - torch.logsumexp(log_w, 0))
            out[variant].append(pit(belief, r["truth"]))
            ess[variant].append(belief.ess)
    return {"pits": out, "rates": rates, "min_ess": {v: float(min(e)) for v, e in ess.items()}}


def every_attempt_pits(runs: list[dict], obj: str, path: Path, num_particles: int, seed: int) -> dict:
    """``{"pits": {attempt: [pit dict per run]}, "ess": {attempt: [ESS per run]}}``: the posterior
    after each attempt of every run, by importance sampling from the prior with the shipped
    likelihood (``model.log_likelihood``, tempered as updates are), one cloud per run."""
    import torch

    from experiments.calibration import pit, recorded_attempt
    from probgrasp import model as gm
    from probgrasp.belief import ParticleBelief
    from probgrasp.gp.checkpoint import load_models
    from probgrasp.priors import get_prior

    models = load_models(path, expected_object=obj)
    out, ess = {}, {}
    for i, r in enumerate(runs):
        prior = get_prior(r["uncertainty"])
        drawn = gm.sample_prior(prior, num_particles, seed=seed + i)
        poses = torch.stack([drawn[k] for k in ("x", "y", "theta")], -1)
        log_w = torch.zeros(num_particles, dtype=torch.float64)
        for t, attempt in enumerate(r["attempts_log"]):
            grasp, z = recorded_attempt(attempt)
            log_w = log_w + gm.log_likelihood(models, grasp, z, poses)
            belief = ParticleBelief(prior, models, drawn, log_w - torch.logsumexp(log_w, 0))
            out.setdefault(t + 1, []).append(pit(belief, r["truth"]))
            ess.setdefault(t + 1, []).append(belief.ess)
    return {"pits": out, "ess": ess}


def coverage(pits: list[dict], axis: str) -> dict:
    from probgrasp.study import wilson

    u = [p[axis] for p in pits if axis in p]
    n = len(u)
    inside90, inside50 = sum(0.05 <= v <= 0.95 for v in u), sum(0.25 <= v <= 0.75 for v in u)
    return {"n": n, "coverage90": inside90 / n, "coverage90_ci": list(wilson(inside90, n)), "coverage50": inside50 / n,
            "coverage50_ci": list(wilson(inside50, n))}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=Path, default=Path("logs/calibration/calibration.json"), help="an experiments.calibration JSON")
    parser.add_argument("--particles", type=positive_int, default=20000, help="prior draws for importance sampling")
    parser.add_argument("--seed", type=int, default=5)
    parser.add_argument("--out", type=output_dir, default=Path("logs/calibration_by_is"))
    parser.add_argument("--objects", type=choice_list(("box", "cylinder", "mug")), default=None, help="only these objects' runs")
    parser.add_argument("--every-attempt", action="store_true",
                        help="also recompute the posterior after every attempt with the shipped likelihood (slower)")
    parser.add_argument("--models-dir", type=Path, default=None, help="read the objects' models here first (default: the shipped ones)")
    args = parser.parse_args(argv)
    runs = recorded_runs(parser, args.runs)
    paths = checkpoints_for(parser, runs, args.models_dir, args.objects, args.runs)
    rows, rates, min_ess, later = [], {}, {}, []
    for obj in paths:
        mine = [r for r in runs if r["object"] == obj]
        if args.every_attempt:
            result = every_attempt_pits(mine, obj, paths[obj], args.particles, args.seed)
            for t, pits in result["pits"].items():
                ess = sorted(result["ess"][t])
                for axis in ("x", "y", "theta"):
                    belief = [r["attempts_log"][t - 1]["pit"] for r in mine]
                    if axis not in belief[0]:
                        continue
                    row = {"object": obj, "attempt": t, "axis": axis, "belief": coverage(belief, axis), "shipped": coverage(pits, axis),
                           "min_ess": ess[0], "median_ess": ess[len(ess) // 2]}
                    later.append(row)
                    print(f"{obj} after {t} {axis}: 90% coverage belief {row['belief']['coverage90']:.3f}, importance sampling "
                          f"{row['shipped']['coverage90']:.3f}; 50%: {row['belief']['coverage50']:.3f}, {row['shipped']['coverage50']:.3f} "
                          f"(ESS smallest {ess[0]:.0f}, median {row['median_ess']:.0f})")
        result = first_attempt_pits(mine, obj, paths[obj], args.particles, args.seed)
        rates[obj] = result["rates"]
        min_ess[obj] = result["min_ess"]
        belief = [r["attempts_log"][0]["pit"] for r in mine]
        for axis in ("x", "y", "theta"):
            if axis not in belief[0]:
                continue
            row = {"object": obj, "axis": axis, "belief": coverage(belief, axis)}
            row.update({v: coverage(result["pits"][v], axis) for v in VARIANTS})
            rows.append(row)
            print(f"{obj} {axis}: 90% coverage belief {row['belief']['coverage90']:.3f}, "
                  + ", ".join(f"{v} {row[v]['coverage90']:.3f}" for v in VARIANTS)
                  + f"; 50%: belief {row['belief']['coverage50']:.3f}, " + ", ".join(f"{v} {row[v]['coverage50']:.3f}" for v in VARIANTS))
    report = {"runs": str(args.runs), "models_dir": None if args.models_dir is None else str(args.models_dir), "particles": args.particles, "rates": rates, "min_ess": min_ess, "rows": rows}
    if args.every_attempt:
        report["every_attempt"] = later
    for obj, e in min_ess.items():
        print(f"{obj}: smallest effective sample size over the runs " + ", ".join(f"{v} {x:.0f}" for v, x in e.items()))
    print(f"wrote {write_json(args.out / 'calibration_by_is.json', report)}")
    return report


if __name__ == "__main__":
    main()
