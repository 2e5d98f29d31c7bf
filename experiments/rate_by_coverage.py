"""The likelihood's learning rate chosen by coverage against the simulator, on runs kept apart.

    python -m experiments.rate_by_coverage --runs logs/calibration/calibration.json --fit-runs 200 \\
        --out logs/rate_by_coverage [--models-dir DIR] [--write-models DIR]

The shipped rate (``probgrasp.gp.tempering``) is a sandwich on the training split's held-out
grasps; both that and the sandwich on calibration episodes (``experiments.rate_from_episodes``)
target the curvature of the likelihood, which is only a proxy for what the belief is asked: that
its credible intervals hold the truth as often as they say. This chooses the rate by that
directly, the generalised-posterior calibration of Syring and Martin (2019, "Calibrating general
posterior credible regions", Biometrika 106) with the simulator in place of their bootstrap: for
each object, a rate per grasp type is chosen on a grid (``RATES``) to minimise

    sum over attempts 1-3 and identifiable axes (x, y, theta modulo symmetry) of
    (coverage of the 90% central interval - 0.9)^2 + (coverage of the 50% one - 0.5)^2

over the first ``--fit-runs`` runs of each object in a calibration JSON (their recorded grasps
and readings at their true poses). Each run's posterior after every attempt is recomputed by
importance sampling from ``--particles`` prior draws (a cloud of its own per run, as
``experiments.calibration_by_is``, whose posteriors agree with the belief's within 0.04 in
coverage), so that every grid point costs one reweighting and not a new belief: the untempered
log-likelihood of each attempt is computed once per draw and the posterior of rates ``w`` is
``prior x prod_t p(z_t | r_t)^(w_type(t))``. A grasp type no fitting run attempted keeps its
shipped rate. The runs after the first ``--fit-runs`` are not used, so that they can judge the
chosen rates (``experiments.calibration_replay --runs RUNS --models-dir DIR --skip N``, the same
runs file: the same grasps, the belief itself). The current rates compete with the grid: where
none of its points does better, they stay.

Writes ``OUT/rate_by_coverage.json`` (per object: the chosen and the shipped rates, the loss of
each, the coverage of every fitting attempt and axis under both, the effective sample sizes, and
the loss over the grid) and prints the choice; with ``--write-models DIR``, a copy of each
object's models with the chosen rates at ``DIR/<object>/`` (the source and the choice recorded in
the sidecar's ``tempering``), for the replay. ``--models-dir DIR`` scores with the models at
``DIR/<object>/models.pt`` instead of the shipped ones.
"""

from __future__ import annotations

import argparse
import itertools
import shutil
from pathlib import Path

from experiments._args import choice_list, output_dir, positive_int
from experiments.calibration import checkpoints_for, recorded_runs
from probgrasp.io import write_json

RATES = tuple(round(0.2 + 0.05 * i, 2) for i in range(17))  # 0.2 ... 1.0
LEVELS = {"coverage90": (0.05, 0.95, 0.9), "coverage50": (0.25, 0.75, 0.5)}  # PIT band, nominal coverage


def weighted_pits(poses, truth, log_w, symmetry: int):
    """Posterior CDFs at ``truth (3,)`` of each axis for ``C`` weightings ``log_w (C, N)`` of the
    draws ``poses (N, 3)``: ``{axis: (C,)}``, ties counted half, theta about each weighting's
    circular mean modulo the symmetry (``experiments.calibration.pit``, batched)."""
    import torch

    from probgrasp.belief import circular_mean
    from probgrasp.pose import wrap_symmetric

    w = torch.softmax(log_w, -1)

    def cdf(values, t):  # values (C, N) or (N,), t (C, 1) or scalar
        return (w * ((values < t).to(w.dtype) + 0.5 * (values == t).to(w.dtype))).sum(-1)

    out = {"x": cdf(poses[:, 0], float(truth[0])), "y": cdf(poses[:, 1], float(truth[1]))}
    if symmetry >= 1:
        centre = circular_mean(poses[:, 2], w, symmetry)  # (C,)
        theta = wrap_symmetric(poses[None, :, 2] - centre[:, None], symmetry)
        out["theta"] = cdf(theta, wrap_symmetric(float(truth[2]) - centre, symmetry)[:, None])
    return out


def run_log_likelihoods(models, run: dict, num_draws: int, seed: int):
    """The prior draws ``(N, 3)`` of one run's cloud and the untempered log-likelihood ``(T, N)``
    of each recorded attempt at them (stretched where the models have a stretch, as the belief
    reads it), with the attempts' grasp types."""
    import torch

    from experiments.calibration import recorded_attempt
    from probgrasp import model as gm
    from probgrasp import sensing
    from probgrasp.pose import Pose2D
    from probgrasp.priors import get_prior

    drawn = gm.sample_prior(get_prior(run["uncertainty"]), num_draws, seed=seed)
    poses = torch.stack([drawn[k] for k in ("x", "y", "theta")], -1)
    rows, types = [], []
    for attempt in run["attempts_log"]:
        grasp, z = recorded_attempt(attempt)
        relative = gm.likelihood_poses(models, grasp.approach, (grasp, z), Pose2D.from_tensor(poses))  # stretched as the belief's
        pred = gm.predict_for_likelihood(models, relative, grasp.approach, gm.LIKELIHOOD_HEADS)
        rows.append(sensing.log_prob(pred, z))
        types.append(grasp.approach)
    return poses, torch.stack(rows), types


def fit_object(models, runs: list[dict], num_draws: int, seed: int, progress: bool = True) -> dict:
    """The grid search for one object's ``runs`` (see the module docstring): the chosen rates per
    grasp type, the shipped ones, their losses and coverages, and the loss over the grid."""
    import torch
    from tqdm import tqdm

    from probgrasp import sensing

    type_names = list(models.grasp_types)
    shipped = {t: float(sensing.learning_rate(models.types[t].params)) for t in type_names}
    combos = torch.tensor(list(itertools.product(RATES, repeat=len(type_names))), dtype=torch.float64)  # (C, types)
    shipped_row = torch.tensor([[shipped[t] for t in type_names]], dtype=torch.float64)
    grid = torch.cat([combos, shipped_row])  # the last row: the shipped rates
    axes = ["x", "y", "theta"] if models.symmetry >= 1 else ["x", "y"]
    attempts = len(runs[0]["attempts_log"])
    if any(len(r["attempts_log"]) != attempts for r in runs):
        raise ValueError(f"{models.object_name}: the runs have different numbers of attempts; coverage per attempt needs them equal")
    inside = {level: torch.zeros(len(grid), attempts, len(axes), dtype=torch.float64) for level in LEVELS}
    ess = torch.zeros(len(grid), attempts, len(runs), dtype=torch.float64)
    used = set()
    for i, run in enumerate(tqdm(runs, desc=f"{models.object_name} runs", disable=not progress)):
        poses, loglik, types = run_log_likelihoods(models, run, num_draws, seed + i)
        used.update(types)
        column = torch.tensor([type_names.index(t) for t in types])
        log_w = torch.zeros(len(grid), poses.shape[0], dtype=torch.float64)
        for t in range(len(types)):
            log_w = log_w + grid[:, column[t], None] * loglik[t]
            w = torch.softmax(log_w, -1)
            ess[:, t, i] = 1.0 / (w * w).sum(-1)
            pits = weighted_pits(poses, run["truth"], log_w, models.symmetry)
            for a, axis in enumerate(axes):
                for level, (lo, hi, _) in LEVELS.items():
                    inside[level][:, t, a] += ((pits[axis] >= lo) & (pits[axis] <= hi)).to(torch.float64)
    coverage = {level: v / len(runs) for level, v in inside.items()}
    loss = sum((coverage[level] - nominal) ** 2 for level, (_, _, nominal) in LEVELS.items()).sum((1, 2))  # (C + 1,)
    # A type no run attempted has no say in the loss: it keeps the shipped rate.
    free = [k for k, t in enumerate(type_names) if t in used]
    on_grid = torch.ones(len(combos), dtype=torch.bool)
    for k, t in enumerate(type_names):
        if k not in free:
            on_grid &= combos[:, k] == RATES[min(range(len(RATES)), key=lambda j: abs(RATES[j] - shipped[t]))]
    # The current rates compete with the grid: a grid no better than them leaves them in place.
    candidates = torch.cat([torch.nonzero(on_grid).flatten(), torch.tensor([len(grid) - 1])])
    best = int(candidates[torch.argmin(loss[candidates])])
    chosen = {t: (float(grid[best, k]) if k in free else shipped[t]) for k, t in enumerate(type_names)}
    ties = int((loss[candidates] == loss[best]).sum())  # coverage is a count: equal losses are common

    def table(row: int) -> list[dict]:
        return [{"attempt": t + 1, "axis": axis, **{level: float(coverage[level][row, t, a]) for level in LEVELS},
                 "median_ess": float(ess[row, t].median()), "min_ess": float(ess[row, t].min())}
                for t in range(attempts) for a, axis in enumerate(axes)]

    return {"object": models.object_name, "runs": len(runs), "draws": num_draws, "grasp_types": type_names,
            "attempted_types": sorted(used), "chosen": chosen, "shipped": shipped,
            "loss_chosen": float(loss[best]), "loss_shipped": float(loss[-1]), "tied_at_minimum": ties,
            "coverage_chosen": table(best), "coverage_shipped": table(len(grid) - 1),
            "grid": [{"rates": {t: (float(grid[c, k]) if k in free else shipped[t]) for k, t in enumerate(type_names)}, "loss": float(loss[c])}
                     for c in candidates.tolist()]}


def write_models(source_dir: Path, out_dir: Path, result: dict, runs_path: Path, command: str) -> Path:
    """A copy of ``source_dir`` (an object's models directory) at ``out_dir`` with the chosen
    rates in its checkpoint; the sidecar's ``tempering`` records where they came from and
    ``rate_command`` the ``command`` that chose them."""
    import torch

    from probgrasp.gp.checkpoint import load_models, resave_models

    if out_dir.resolve() != source_dir.resolve():
        shutil.copytree(source_dir, out_dir, dirs_exist_ok=True)
    path = out_dir / "models.pt"
    models = load_models(path, expected_object=result["object"])
    meta = dict(models.metadata)
    tempering = dict(meta.get("tempering", {}))
    for approach, rate in result["chosen"].items():
        models.types[approach].constants["temperature"] = torch.tensor(rate, dtype=torch.float64)
        models.types[approach].refresh()
        earlier = tempering.get(approach, {})
        # The sandwich rate the training set; a second fit starts from the first fit's rate.
        sandwich = earlier.get("coverage_fit", {}).get("sandwich", result["shipped"][approach])
        tempering[approach] = {**earlier, "temperature": rate,
                               "coverage_fit": {"runs": str(runs_path), "fit_runs": result["runs"], "draws": result["draws"],
                                                "attempted": approach in result["attempted_types"], "sandwich": sandwich,
                                                "object_loss": result["loss_chosen"], "object_loss_before": result["loss_shipped"]}}
    meta["tempering"] = tempering
    meta["rate_command"] = command
    return resave_models(models, path, meta)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=Path, default=Path("logs/calibration/calibration.json"), help="an experiments.calibration JSON")
    parser.add_argument("--fit-runs", type=positive_int, default=200, help="fit on each object's first N runs (the rest stay out)")
    parser.add_argument("--particles", type=positive_int, default=20000, help="prior draws per run for importance sampling")
    parser.add_argument("--seed", type=int, default=5)
    parser.add_argument("--objects", type=choice_list(("box", "cylinder", "mug")), default=None, help="only these objects' runs")
    parser.add_argument("--out", type=output_dir, default=Path("logs/rate_by_coverage"))
    parser.add_argument("--models-dir", type=Path, default=None, metavar="DIR",
                        help="score with the models at DIR/<object>/models.pt (default: the shipped ones)")
    parser.add_argument("--write-models", type=Path, default=None, metavar="DIR",
                        help="write each object's models with the chosen rates to DIR/<object>/")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    runs = recorded_runs(parser, args.runs)
    import torch

    from probgrasp.gp.checkpoint import load_models

    paths = checkpoints_for(parser, runs, args.models_dir, args.objects, args.runs)
    torch.set_num_threads(1)
    results = {}
    for obj, path in paths.items():
        mine = [r for r in runs if r["object"] == obj][:args.fit_runs]  # file order, as calibration_replay --skip
        models = load_models(path, expected_object=obj)
        if any(t.params.temperature_far is not None for t in models.types.values()):
            parser.error(f"{path} has a far rate (SensorParams.temperature_far): one rate per grasp type would replace both of it")
        result = results[obj] = fit_object(models, mine, args.particles, args.seed, progress=not args.quiet)
        print(f"{obj}: rates " + ", ".join(f"{t} {result['shipped'][t]:.2f} -> {result['chosen'][t]:.2f}" for t in result["grasp_types"])
              + f"; coverage loss on {len(mine)} runs {result['loss_shipped']:.4f} -> {result['loss_chosen']:.4f}")
        if args.write_models is not None:
            command = (f"python -m experiments.rate_by_coverage --runs {args.runs} --fit-runs {args.fit_runs} --particles {args.particles} "
                       f"--seed {args.seed} --objects {obj}" + ("" if args.models_dir is None else f" --models-dir {args.models_dir}")
                       + f" --out {args.out} --write-models {args.write_models}")
            written = write_models(path.parent, args.write_models / obj, result, args.runs, command)
            print(f"wrote {written}")
    report = {"runs": str(args.runs), "models_dir": None if args.models_dir is None else str(args.models_dir), "fit_runs": args.fit_runs,
              "particles": args.particles, "seed": args.seed, "rates": list(RATES), "objects": results}
    print(f"wrote {write_json(args.out / 'rate_by_coverage.json', report)}")
    return report


if __name__ == "__main__":
    main()
