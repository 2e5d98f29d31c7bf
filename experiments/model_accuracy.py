"""Held-out accuracy of an object's shipped models on freshly simulated grasps.

    python -m experiments.model_accuracy --object box --grasps 600 --seed 1 --out logs/accuracy/box

Simulates ``--grasps`` new grasps (split evenly over the grasp types) at relative poses drawn
from the training mixture with a random stream that training never uses, predicts them with
``models/<object>/models.pt``, and writes ``OUT/accuracy.json``: pooled metrics (``shake_auc``,
``shake_accuracy``, ``shake_brier``, ``epsilon_r2``, ``epsilon_rmse``, ``joint_rmse``,
``joint_coverage95``, ``pad_accuracy``, ...), the same per grasp type, and a learning curve
(models refitted on growing subsets of the stored training data, scored on the same fresh
grasps) drawn in ``OUT/learning_curve.png``. ``--compare-multitask`` also measures independent
joint GPs against a multitask (LMC) GP on the same data.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from experiments._args import object_name, output_dir, positive_int, seed
from probgrasp.gp.checkpoint import load_models
from probgrasp.gp.dataset import GraspDataset
from probgrasp.accuracy import accuracy_report
from probgrasp.gp.models import GraspTypeModels, TrainConfig, closed_fingers, features
from probgrasp.io import write_json

CURVE_METRICS = ("shake_auc", "joint_coverage95", "joint_rmse", "pad_accuracy")


def fresh_dataset(object_name: str, approach: str, num: int, seed: int, type_index: int, workers: int) -> GraspDataset:
    """Grasps at relative poses from the stream ``[seed, 7919, type_index]``: a sequence seed,
    so it never coincides with training's integer seeds."""
    from probgrasp.recipe.build import simulate_dataset

    return simulate_dataset(object_name, approach, num, np.random.SeedSequence([seed, 7919, type_index]), workers, progress=False)


def pooled(datasets: list[GraspDataset]) -> GraspDataset:
    from dataclasses import fields

    return GraspDataset(**{f.name: np.concatenate([getattr(d, f.name) for d in datasets]) for f in fields(GraspDataset)})


def structure_ablations(pred, data: GraspDataset) -> dict:
    """Held-out NLPD (nats per grasp, lower is better) of the sensor model as trained and with
    parts of its structure removed, on the same readings: the continuous readings independent
    within an attempt (no ``reading_corr``), fingers 1 and 2 scored independently (no tie), and
    both."""
    from dataclasses import replace

    from probgrasp.accuracy import per_grasp

    p = pred.params
    eye = torch.eye(p.reading_corr.shape[0], dtype=p.reading_corr.dtype)
    variants = {"as_trained": p, "independent_readings": replace(p, reading_corr=eye), "no_tie": replace(p, tied=False),
                "independent": replace(p, reading_corr=eye, tied=False)}
    out = {}
    for name, params in variants.items():
        variant = pred.map(lambda t: t)
        variant.params = params
        out[name] = float(np.mean(per_grasp(variant, data)["nlpd"]))
    out["tied"] = bool(pred.params.tied)
    return out


def learning_curve(train: GraspDataset, test: GraspDataset, sizes: list[int], config: TrainConfig, seed: int) -> list[dict]:
    rows = []
    order = np.random.default_rng(seed).permutation(len(train))
    for size in sizes:
        models = GraspTypeModels.fit(train.subset(order[:size]), config, seed=seed)
        report = accuracy_report(models.predict_flat(features(torch.as_tensor(test.relative), config.symmetry)), test)
        rows.append({"train_size": size, **{k: report[k] for k in CURVE_METRICS}})
    return rows


def plot_curve(rows: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(CURVE_METRICS), figsize=(4 * len(CURVE_METRICS), 3.2))
    sizes = [r["train_size"] for r in rows]
    for ax, metric in zip(axes, CURVE_METRICS):
        ax.plot(sizes, [r[metric] for r in rows], "o-")
        ax.set_xscale("log")
        ax.set_xlabel("training grasps")
        ax.set_title(metric)
        ax.grid(alpha=0.3)
    axes[1].axhspan(0.90, 0.98, color="green", alpha=0.1, label="target")
    axes[1].legend()
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def compare_multitask(train: GraspDataset, test: GraspDataset, num_inducing: int, iterations: int, seed: int, symmetry: int = 1) -> dict:
    """Independent SVGPs against an LMC multitask SVGP for the six joint angles, both with
    Gaussian likelihoods, on the grasps where no finger closed to its limit (both models then see
    the same points). Held-out RMSE and mean negative log predictive density."""
    import gpytorch

    from probgrasp.gp.svgp import fit_svgp, model_predict

    keep = lambda d: ~closed_fingers(torch.as_tensor(d.joint_angles)).any(1).numpy()  # noqa: E731
    xtr = features(torch.as_tensor(train.relative[keep(train)]), symmetry)
    ytr = torch.as_tensor(train.joint_angles[keep(train)])
    xte = features(torch.as_tensor(test.relative[keep(test)]), symmetry)
    yte = torch.as_tensor(test.joint_angles[keep(test)])

    start = time.perf_counter()
    model, likelihood, _ = fit_svgp(xtr, ytr.T, "gaussian", num_inducing=num_inducing, iterations=iterations, seed=seed)
    mean, var = model_predict(model, xte)
    var = var + likelihood.noise.detach().reshape(-1, 1)
    independent = {"rmse": float(((mean.T - yte) ** 2).mean().sqrt()),
                   "nlpd": float(-torch.distributions.Normal(mean.T, var.T.sqrt()).log_prob(yte).mean()),
                   "fit_s": time.perf_counter() - start}

    class LMC(gpytorch.models.ApproximateGP):
        def __init__(self, num_latents: int, num_tasks: int):
            z = xtr[torch.randperm(len(xtr), generator=torch.Generator().manual_seed(seed))[:num_inducing]]
            batch = torch.Size([num_latents])
            q = gpytorch.variational.CholeskyVariationalDistribution(num_inducing, batch_shape=batch)
            base = gpytorch.variational.VariationalStrategy(self, z.expand(num_latents, -1, -1).clone(), q, learn_inducing_locations=True)
            super().__init__(gpytorch.variational.LMCVariationalStrategy(base, num_tasks=num_tasks, num_latents=num_latents, latent_dim=-1))
            self.mean_module = gpytorch.means.ConstantMean(batch_shape=batch)
            self.covar_module = gpytorch.kernels.ScaleKernel(gpytorch.kernels.MaternKernel(nu=2.5, ard_num_dims=xtr.shape[-1], batch_shape=batch), batch_shape=batch)

        def forward(self, x):
            return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))

    start = time.perf_counter()
    lmc = LMC(3, 6).double()
    lik = gpytorch.likelihoods.MultitaskGaussianLikelihood(num_tasks=6, rank=0).double()
    mll = gpytorch.mlls.VariationalELBO(lik, lmc, num_data=len(xtr))
    optimiser = torch.optim.Adam(list(lmc.parameters()) + list(lik.parameters()), lr=0.03)
    lmc.train()
    lik.train()
    for _ in range(iterations):
        optimiser.zero_grad()
        (-mll(lmc(xtr), ytr)).backward()
        optimiser.step()
    lmc.eval()
    lik.eval()
    with torch.no_grad():
        out = lik(lmc(xte))
    multitask = {"rmse": float(((out.mean - yte) ** 2).mean().sqrt()),
                 "nlpd": float(-torch.distributions.Normal(out.mean, out.variance.sqrt()).log_prob(yte).mean()),
                 "fit_s": time.perf_counter() - start, "num_latents": 3}
    better = "independent" if independent["nlpd"] <= multitask["nlpd"] else "multitask"
    return {"independent": independent, "multitask_lmc": multitask, "train_points": int(len(xtr)), "test_points": int(len(xte)),
            "better_by_nlpd": better}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--object", type=object_name, required=True)
    parser.add_argument("--grasps", type=positive_int, default=600, help="fresh grasps in all, split over the grasp types")
    parser.add_argument("--seed", type=seed, default=1)
    parser.add_argument("--out", type=output_dir, required=True)
    parser.add_argument("--workers", type=positive_int, default=2)
    parser.add_argument("--curve-type", default="side", help="grasp type whose learning curve is drawn ('' for none)")
    parser.add_argument("--curve-sizes", default="100,200,400,800,all")
    parser.add_argument("--compare-multitask", action="store_true")
    args = parser.parse_args(argv)
    sizes = [item.strip() for item in args.curve_sizes.split(",")]
    if not all(s == "all" or (s.isdigit() and int(s) > 0) for s in sizes):
        parser.error(f"argument --curve-sizes: must be ints >= 1 or 'all', comma-separated, got {args.curve_sizes!r}")

    started = time.perf_counter()
    models = load_models(args.object)
    if args.curve_type and args.curve_type not in models.grasp_types:
        parser.error(f"argument --curve-type: unknown grasp type {args.curve_type!r}; known: {', '.join(models.grasp_types)} ('' for none)")
    per_type_data, per_type = {}, {}
    share = max(1, args.grasps // len(models.grasp_types))
    for k, approach in enumerate(models.grasp_types):
        data = fresh_dataset(args.object, approach, share, args.seed, k, args.workers)
        per_type_data[approach] = data
        type_models = models.types[approach]
        pred = type_models.predict_flat(features(torch.as_tensor(data.relative), type_models.symmetry))
        per_type[approach] = {"grasps": len(data), **accuracy_report(pred, data), "structure": structure_ablations(pred, data)}
        per_type[approach]["_pred"] = pred
    # Pooled metrics: every fresh grasp with its own type's prediction.
    all_data = pooled(list(per_type_data.values()))
    pairs = [(per_type[t].pop("_pred"), per_type_data[t]) for t in models.grasp_types]
    report = {"object": args.object, "grasps": len(all_data), "seed": args.seed, **accuracy_report(pairs),
              "per_type": per_type, "training": models.metadata.get("data", {}),
              "training_seed": models.metadata.get("seed"), "held_out_stream": f"SeedSequence([{args.seed}, 7919, type_index])"}

    args.out.mkdir(parents=True, exist_ok=True)
    from probgrasp.gp.training import split
    from probgrasp.gp.checkpoint import checkpoint_path

    data_dir = checkpoint_path(args.object).parent
    if args.curve_type:
        k = list(models.grasp_types).index(args.curve_type)
        train, _ = split(GraspDataset.load(data_dir / f"data_{args.curve_type}.npz"), models.metadata["seed"] + k)
        sizes = [len(train) if s == "all" else min(int(s), len(train)) for s in sizes]
        config = models.types[args.curve_type].config
        report["learning_curve"] = {"grasp_type": args.curve_type,
                                    "rows": learning_curve(train, per_type_data[args.curve_type], sizes, config, args.seed)}
        plot_curve(report["learning_curve"]["rows"], args.out / "learning_curve.png",
                   f"{args.object}, {args.curve_type} grasps: held-out accuracy against training size")
    if args.compare_multitask:
        k = list(models.grasp_types).index("side")
        train, _ = split(GraspDataset.load(data_dir / "data_side.npz"), models.metadata["seed"] + k)
        config = models.types["side"].config
        report["multitask_comparison"] = compare_multitask(train, per_type_data["side"], config.num_inducing, config.iterations, args.seed,
                                                           config.symmetry)
    report["elapsed_s"] = time.perf_counter() - started
    path = write_json(args.out / "accuracy.json", report)
    print(f"{args.object}: shake AUC {report['shake_auc']:.3f}, accuracy {report['shake_accuracy']:.3f}, joint 95% coverage "
          f"{report['joint_coverage95']:.3f}, joint RMSE {report['joint_rmse']:.3f} rad, pad accuracy {report['pad_accuracy']:.3f}, "
          f"epsilon R2 {report['epsilon_r2']:.3f}; wrote {path}")
    return report


if __name__ == "__main__":
    main()
