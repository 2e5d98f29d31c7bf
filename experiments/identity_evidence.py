"""Why an object is misread: each object's evidence for an identity run's readings, by site.

    python -m experiments.identity_evidence --runs logs/identity/identity.json --out logs/identity_evidence \\
        [--methods stability,identify] [--draws 4000] [--attempts 2] [--rate-factors 0.5,1,2] [--models-dir DIR] [--workers 2]

For every recorded episode of an ``experiments.identity`` run whose method did not know the
object, and for its first ``t`` attempts (``t = 1 .. --attempts``), this computes each object's
log evidence ``log Z_k = log mean_i L_k(z_1..t | O_i)`` by importance sampling from the pose
prior (``--draws`` draws shared by the objects, each likelihood at the objects' common learning
rate, as the belief and ``identity.reference_object_probs`` weigh them), and splits it exactly as

    log Z_k = E_k[log L_k] - KL(p_k(O | z) || p(O)),    E_k[log L_k] = sum over sites of E_k[log L_k,site]

(``E_k``: under object ``k``'s importance-weighted posterior over the pose; the sites are
``model.SITE_PARTS``: joints and pads, the approach stop, the shake). An object wins either by
fitting the readings better at its posterior poses (a larger ``E_k`` of some site) or by
committing less (a smaller KL: a broad set of poses explains the readings about as well). Also
the true object's log-likelihood at the true pose, by site, and each object's largest over the
draws.

Per (true object, method, attempts) the report averages, over the episodes in which another
object has the largest evidence (``misread``), the differences true object minus that winner;
and counts the winners. ``--rate-factors``: the same episodes' P(true object) with the common
rate scaled by each factor, their mean log score and identified fraction (is the identity's
rate too small or too large for the simulator? the log score of held-out episodes says).
``--models-dir DIR`` scores the same readings with the objects' models read there first (the
shipped ones for an object it lacks): what other models would have made of them. Writes
``OUT/identity_evidence.json`` (config, rows, per-episode values) and ``OUT/identity_evidence.md``.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from experiments._args import output_dir, positive_int
from experiments._jobs import run_jobs
from probgrasp.io import atomic_write, write_json

_MODELS: dict = {}


def evidence(models, prior, attempts: list, poses, truth=None, true_object: int | None = None, factors: tuple = ()) -> dict:
    """Per object, the evidence of ``attempts`` (``(Grasp, Readings)``) and its split (module
    docstring) over the pose draws ``poses (N, 3)``: ``{name: {"log_z", "fit": {site: E_k},
    "kl", "best"}}``; with ``truth`` (3 numbers) and ``true_object`` (an index), that object's
    entry also has ``at_truth``: its log-likelihood at the truth by site. ``factors``: each
    object's probability with every log-likelihood times each factor (the common learning rate
    scaled), under ``"p_by_factor"``."""
    import torch

    from experiments.identity import draw_log_likelihoods
    from probgrasp import model as gm

    sites = draw_log_likelihoods(models, attempts, poses)  # {part: (K, N)}
    total = sum(sites.values())
    log_z = torch.logsumexp(total, 1) - math.log(len(poses))
    weights = torch.softmax(total, 1)
    out = {}
    for j, name in enumerate(models.names):
        fit = {part: float((weights[j] * v[j]).sum()) for part, v in sites.items()}
        out[name] = {"log_z": float(log_z[j]), "fit": fit, "kl": sum(fit.values()) - float(log_z[j]), "best": float(total[j].max())}
    if truth is not None:
        at = torch.tensor([truth], dtype=torch.float64)
        one = gm.site_log_likelihoods(models, attempts, at, objects=torch.tensor([true_object]))
        out[models.names[true_object]]["at_truth"] = {part: float(v.sum()) for part, v in one.items()}
    log_prior = torch.log(prior.probs)
    probs = torch.softmax(log_z + log_prior, 0).tolist()
    for name, p in zip(models.names, probs):
        out[name]["p"] = p
    for c in factors:
        scaled = torch.softmax(torch.logsumexp(c * total, 1) + log_prior, 0).tolist()
        for name, p in zip(models.names, scaled):
            out[name].setdefault("p_by_factor", []).append(p)
    return out


def run_one(job: dict) -> dict:
    import torch

    from experiments.calibration import recorded_attempt
    from experiments.identity import reference_poses
    from probgrasp.identity import ObjectModels
    from probgrasp.priors import get_prior, unknown_object

    torch.set_num_threads(1)
    run = job["run"]
    objects = tuple(run["objects"])
    cached = (objects, job["models_dir"])
    if cached not in _MODELS:
        _MODELS[cached] = ObjectModels.load(objects, models_dir=job["models_dir"])
    models = _MODELS[cached]
    prior = unknown_object(list(objects), pose=get_prior(run["uncertainty"]))
    poses = reference_poses(prior, job["draws"], run["seed"])
    attempts = [recorded_attempt(a) for a in run["attempts_log"]]
    by_attempt = [evidence(models, prior, attempts[:t], poses, run["truth"], objects.index(run["object"]), tuple(job["factors"]))
                  for t in range(1, min(job["attempts"], len(attempts)) + 1)]
    return {key: run[key] for key in ("object", "method", "trial", "truth")} | {"by_attempt": by_attempt}


def summarise(episodes: list[dict], attempts: int) -> list[dict]:
    rows = []
    for obj in dict.fromkeys(e["object"] for e in episodes):
        for method in dict.fromkeys(e["method"] for e in episodes):
            for t in range(attempts):
                chosen = [e["by_attempt"][t] for e in episodes if e["object"] == obj and e["method"] == method and len(e["by_attempt"]) > t]
                if not chosen:
                    continue
                winners = [max(ev, key=lambda name: ev[name]["log_z"]) for ev in chosen]
                misread = [(ev, w) for ev, w in zip(chosen, winners) if w != obj]
                row = {"object": obj, "method": method, "attempts": t + 1, "episodes": len(chosen), "misread": len(misread),
                       "winners": {w: winners.count(w) for w in dict.fromkeys(winners)}}
                if misread:
                    diff = lambda f: float(np.mean([f(ev[obj]) - f(ev[w]) for ev, w in misread]))  # noqa: E731
                    parts = list(misread[0][0][obj]["fit"])
                    row["true_minus_winner"] = {"log_z": diff(lambda e: e["log_z"]), "kl": diff(lambda e: e["kl"]),
                                                "best": diff(lambda e: e["best"]), **{f"fit_{p}": diff(lambda e, p=p: e["fit"][p]) for p in parts}}
                    row["true_at_truth_minus_fit"] = {p: float(np.mean([ev[obj]["at_truth"][p] - ev[obj]["fit"][p] for ev, _ in misread])) for p in parts}
                rows.append(row)
    return rows


def rate_scan(episodes: list[dict], factors: list[float], attempts: int) -> list[dict]:
    """Per true object (and ``"all"``) and attempts ``t``, per factor of the common learning
    rate: the mean log score ``log P(true object)`` (floored at 1e-12) and the fraction of
    episodes with P(true) >= 0.9 (an episode that ended sooner keeps its last attempt)."""
    rows = []
    for obj in [*dict.fromkeys(e["object"] for e in episodes), "all"]:
        mine = [e for e in episodes if obj in ("all", e["object"])]
        for t in range(attempts):
            p = np.array([e["by_attempt"][min(t, len(e["by_attempt"]) - 1)][e["object"]]["p_by_factor"] for e in mine])  # (E, F)
            rows.append({"object": obj, "attempts": t + 1, "episodes": len(mine), "factors": list(factors),
                         "log_score": np.log(np.maximum(p, 1e-12)).mean(0).tolist(), "identified": (p >= 0.9).mean(0).tolist()})
    return rows


def rate_markdown(rows: list[dict]) -> str:
    factors = rows[0]["factors"]
    lines = ["| true object | attempts | episodes | " + " | ".join(f"x{c:g}: log P(true) / P >= 0.9" for c in factors) + " |",
             "| --- | --- | --- | " + "--- | " * len(factors)]
    for r in rows:
        cells = " | ".join(f"{ls:.3f} / {f:.2f}" for ls, f in zip(r["log_score"], r["identified"]))
        lines.append(f"| {r['object']} | {r['attempts']} | {r['episodes']} | {cells} |")
    return "\n".join(lines) + "\n"


def markdown(rows: list[dict]) -> str:
    lines = ["| true object | method | attempts | episodes | misread (winners) | log Z | KL | E log L: readings / approach / stable | best pose | "
             "true object at the truth minus its E log L: readings / approach / stable |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        winners = ", ".join(f"{w} {n}" for w, n in r["winners"].items() if w != r["object"]) or "-"
        if "true_minus_winner" in r:
            d, a = r["true_minus_winner"], r["true_at_truth_minus_fit"]
            cells = (f"{d['log_z']:+.1f} | {d['kl']:+.1f} | {d['fit_readings']:+.1f} / {d['fit_approach']:+.1f} / {d['fit_stable']:+.1f} | "
                     f"{d['best']:+.1f} | {a['readings']:+.1f} / {a['approach']:+.1f} / {a['stable']:+.1f}")
        else:
            cells = "- | - | - | - | -"
        lines.append(f"| {r['object']} | {r['method']} | {r['attempts']} | {r['episodes']} | {r['misread']} ({winners}) | {cells} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=Path, default=Path("logs/identity/identity.json"), help="an experiments.identity JSON")
    parser.add_argument("--methods", default=None, help="only these methods' episodes (comma-separated; default: every unknown-object one)")
    parser.add_argument("--draws", type=positive_int, default=4000, help="pose-prior draws per episode (shared by the objects)")
    parser.add_argument("--attempts", type=positive_int, default=2, help="evidence after the first 1 .. ATTEMPTS attempts")
    parser.add_argument("--rate-factors", default=None, metavar="C1,C2,...",
                        help="also score P(true object) with the common learning rate times each factor")
    parser.add_argument("--models-dir", type=Path, default=None, metavar="DIR",
                        help="read the objects' models here first (default: the shipped ones)")
    parser.add_argument("--workers", type=positive_int, default=2)
    parser.add_argument("--out", type=output_dir, default=Path("logs/identity_evidence"))
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    if not args.runs.is_file():
        parser.error(f"--runs: {args.runs} is not a file (run experiments.identity first)")
    runs = [r for r in json.loads(args.runs.read_text())["runs"] if not r["method"].startswith("known:")]
    if args.methods is not None:
        methods = [m.strip() for m in args.methods.split(",")]
        runs = [r for r in runs if r["method"] in methods]
    if not runs:
        parser.error(f"--runs: {args.runs} has no unknown-object episodes{'' if args.methods is None else ' of ' + args.methods}")
    if "grasp" not in runs[0]["attempts_log"][0]:
        parser.error(f"--runs: {args.runs} has no recorded grasps and readings (re-run experiments.identity)")
    try:
        factors = [] if args.rate_factors is None else [float(c) for c in args.rate_factors.split(",")]
    except ValueError:
        parser.error(f"--rate-factors must be comma-separated numbers, got {args.rate_factors!r}")
    if any(not math.isfinite(c) or c <= 0 for c in factors):
        parser.error(f"--rate-factors must be positive, got {args.rate_factors!r}")
    if args.models_dir is not None and not args.models_dir.is_dir():
        parser.error(f"--models-dir: {args.models_dir} is not a directory")
    models_dir = None if args.models_dir is None else str(args.models_dir.resolve())
    started = time.perf_counter()
    jobs = [{"run": r, "draws": args.draws, "attempts": args.attempts, "factors": factors, "models_dir": models_dir} for r in runs]
    episodes = run_jobs(run_one, jobs, args.workers, "evidence", "episode", args.quiet)
    rows = summarise(episodes, args.attempts)
    report = {"config": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()}, "rows": rows, "episodes": episodes,
              "elapsed_s": time.perf_counter() - started}
    text = markdown(rows)
    if factors:
        report["rate_scan"] = rate_scan(episodes, factors, args.attempts)
        text += "\nThe common learning rate scaled (the reference's P(true object) from the same draws):\n\n" + rate_markdown(report["rate_scan"])
    write_json(args.out / "identity_evidence.json", report)
    atomic_write(args.out / "identity_evidence.md", text)
    if not args.quiet:
        print(text)
    return report


if __name__ == "__main__":
    main()
