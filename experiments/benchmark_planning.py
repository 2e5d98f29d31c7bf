"""Time one informative planning decision against a careful unbatched implementation.

    python -m experiments.benchmark_planning --particles 1000 --grasps 200 --samples 16 --out DIR

``informative_step_s``: one full informative decision (GP predictions for every grasp and
particle through the fast path, expected stability, expected entropy over ``--samples``
simulated readings on every particle), with ``tau`` above 1 so that it always explores;
``informative_step_subsampled_s``: the same with the entropy on a systematic subsample of
``--subsample`` particles, as the planners compute it by default, and ``subsample_accuracy`` its
choices against the full computation's beside the full computation's own Monte Carlo noise.
Each batched timing is the best of ``--repeats``. ``per_grasp_loop_s``: the
same decision the way a careful unbatched implementation would compute it: a Python loop over
grasps, each grasp's predictions through the GPyTorch model call for all particles, then its
entropy sample by sample (vectorised over particles only), from the same random numbers. Both
choices must agree. ``lookahead_step_s``: one lookahead decision (this attempt and the best next
one, ``--next-grasps-default`` next grasps) on the same belief and candidates.
``next_grasps_effect``: over ``--lookahead-trials`` beliefs, how often the lookahead choice with
each second-step set size of ``--next-grasps`` is the choice with every candidate as a possible
next grasp, and the regret when not (the all-candidates value of the reference choice minus
that of the smaller set's choice). ``--particles`` takes a list (e.g. ``1000,10000``). Writes
``OUT/benchmark_planning.json``.
"""

from __future__ import annotations

import argparse
import resource
import time
from pathlib import Path

import torch

from experiments._args import nonnegative_int, object_name, output_dir, positive_int, positive_int_list
from probgrasp.belief import ParticleBelief, discrete_entropy
from probgrasp.gp.checkpoint import load_models
from probgrasp.gp.models import SENSOR_HEADS
from probgrasp.gp.prediction import OffsetPrediction, shifted_poses
from probgrasp.io import write_json
from probgrasp.planning import candidate_grasps, expected_stability, make_planner, predict_grasps
from probgrasp.planning.expected import reading_draws, simulate_readings
from probgrasp.planning.planners import DEFAULT_ENTROPY_PARTICLES
from probgrasp.sensing import learning_rate, log_prob
from probgrasp.priors import large_uncertainty


def per_grasp_loop(belief, models, grasps, num_samples: int, seed: int) -> tuple[int, torch.Tensor]:
    """The decision one grasp at a time: predictions through the GPyTorch model call, then the
    entropy sample by sample (vectorised over particles only), from the planner's random numbers."""
    index = reading_draws(belief.weights, num_samples, seed)
    log_w = belief.log_weights - torch.logsumexp(belief.log_weights, 0)
    stability = torch.empty(len(grasps), dtype=torch.float64)
    entropy = torch.empty(len(grasps), dtype=torch.float64)
    relative = grasps.relative(belief.poses)
    for g in range(len(grasps)):
        pred = models.predict_with_model(relative[g], grasps.approach[g])
        shifted = shifted_poses(relative[g], pred.params)
        if shifted is not None:  # the type's pose offset: the same model at its shifted poses
            pred = OffsetPrediction(models.predict_with_model(shifted[0], grasps.approach[g]), shifted[1])
        stability[g] = pred.stable_prob @ belief.weights
        readings = simulate_readings(pred.map(lambda t: t[None]), index, seed)  # (1, K)
        rate = learning_rate(pred.params)  # updates are tempered (probgrasp.gp.tempering)
        values = [discrete_entropy(log_w + rate * log_prob(pred, readings.map(lambda t: t[0, k]), include_stable=False)) for k in range(num_samples)]
        entropy[g] = torch.stack(values).mean()
    return int(torch.argmin(entropy)), stability


def chunk_timings(models, num_particles: int, num_grasps: int, seed: int, sizes=(16384, 1024)) -> dict:
    """Seconds to predict the sensor heads of ``num_grasps`` candidates at ``num_particles``
    particles with each fast-path chunk size (``LearnedGraspModels.chunk_size``; the best of 3),
    in this run: the one the package uses against the older, larger one."""
    belief = ParticleBelief.from_prior(large_uncertainty(), num_particles, seed=seed, models=models)
    grasps = candidate_grasps(belief, models.grasp_types, num_grasps, seed=seed)
    default = models.chunk_size
    out = {}
    try:
        for size in sizes:
            models.chunk_size = size
            times = []
            for _ in range(3):
                start = time.perf_counter()
                predict_grasps(models, grasps, belief.poses, SENSOR_HEADS)
                times.append(time.perf_counter() - start)
            out[str(size)] = min(times)
    finally:
        models.chunk_size = default
    return out


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def subsample_accuracy(models, num_particles: int, num_grasps: int, num_samples: int, subsample: int, seed: int, trials: int) -> dict:
    """How often the informative choice on a systematic subsample of ``subsample`` particles is
    the full computation's, and the regret when not: the full expected entropy of the thinned
    choice minus the full minimum (nats), over ``trials`` beliefs (``tilted_belief``: uneven
    weights as after an update). The noise floor beside it (``reseeded_*``): the same for the
    full computation with other simulated readings, i.e. how much of the disagreement the Monte
    Carlo estimate of the full computation already has. Both use the same other seed, so neither
    shares the reference's random numbers."""
    from probgrasp.planning.expected import expected_entropy

    same = {"thin": 0, "reseeded": 0}
    regrets = {"thin": [], "reseeded": []}
    for t in range(trials):
        belief = tilted_belief(models, num_particles, seed + t)
        grasps = candidate_grasps(belief, models.grasp_types, num_grasps, seed=seed + t)
        pred = predict_grasps(models, grasps, belief.poses, SENSOR_HEADS)
        full = expected_entropy(belief, grasps, num_samples=num_samples, seed=seed + t, pred=pred)
        # Both with random numbers of their own (the reference's would favour the one sharing them).
        others = {"thin": expected_entropy(belief, grasps, num_samples=num_samples, seed=seed + 1000 + t, max_particles=subsample),
                  "reseeded": expected_entropy(belief, grasps, num_samples=num_samples, seed=seed + 1000 + t, pred=pred)}
        for name, values in others.items():
            choice = int(torch.argmin(values))
            same[name] += int(choice == int(torch.argmin(full)))
            regrets[name].append(float(full[choice] - full.min()))
    return {"trials": trials, "same_choice_fraction": same["thin"] / trials, "mean_regret_nats": sum(regrets["thin"]) / trials,
            "max_regret_nats": max(regrets["thin"]), "reseeded_same_choice_fraction": same["reseeded"] / trials,
            "reseeded_mean_regret_nats": sum(regrets["reseeded"]) / trials, "reseeded_max_regret_nats": max(regrets["reseeded"])}


def tilted_belief(models, num_particles: int, seed: int) -> ParticleBelief:
    """A prior draw reweighted by a random tilt, so that the weights are uneven as after an update."""
    belief = ParticleBelief.from_prior(large_uncertainty(), num_particles, seed=seed + 100, models=models)
    g = torch.Generator().manual_seed(seed + 200)
    belief.log_weights = torch.log_softmax(-((belief.poses[:, :2] - 0.02 * torch.randn(2, generator=g, dtype=torch.float64)) ** 2).sum(1)
                                           / (2 * 0.02**2), 0)
    return belief


def next_grasps_effect(models, num_particles: int, num_grasps: int, num_samples: int, sizes: list[int], seed: int, trials: int) -> dict:
    """Per second-step set size ``M``: the fraction of ``trials`` beliefs on which the lookahead
    choice is the one with all candidates as next grasps, and the mean and max regret (in the
    all-candidates value). The predictions are made once per belief and shared by every size."""
    from probgrasp.gp.models import STABILITY_HEADS
    from probgrasp.planning.lookahead import lookahead_values

    same = {m: 0 for m in sizes}
    regrets = {m: [] for m in sizes}
    for t in range(trials):
        belief = tilted_belief(models, num_particles, seed + t)
        grasps = candidate_grasps(belief, models.grasp_types, num_grasps, seed=seed + t)
        pred = predict_grasps(models, grasps, belief.poses, STABILITY_HEADS + SENSOR_HEADS)
        log_w = belief.log_weights - torch.logsumexp(belief.log_weights, 0)
        reference, _ = lookahead_values(pred, log_w, num_samples=num_samples, seed=seed + t, num_next=len(grasps))
        best = int(torch.argmax(reference))
        for m in sizes:
            values, _ = lookahead_values(pred, log_w, num_samples=num_samples, seed=seed + t, num_next=m)
            choice = int(torch.argmax(values))
            same[m] += int(choice == best)
            regrets[m].append(float(reference[best] - reference[choice]))
    return {"trials": trials, "reference_next_grasps": num_grasps,
            "by_size": [{"next_grasps": m, "same_choice_fraction": same[m] / trials, "mean_regret": sum(regrets[m]) / trials,
                         "max_regret": max(regrets[m])} for m in sizes]}


def best_time(fn, repeats: int) -> float:
    """The shortest of ``repeats`` wall-clock timings of ``fn()`` (seconds): the least disturbed
    by whatever else this machine runs."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def run(models, num_particles: int, num_grasps: int, num_samples: int, seed: int, loop: bool, subsample: int = 0,
        trials: int = 10, next_grasps: int = 40, next_sizes: tuple[int, ...] = (), lookahead_trials: int = 0, repeats: int = 3) -> dict:
    belief = ParticleBelief.from_prior(large_uncertainty(), num_particles, seed=seed, models=models)
    grasps = candidate_grasps(belief, models.grasp_types, num_grasps, seed=seed)
    planner = make_planner("informative", tau=1.01, num_samples=num_samples, seed=seed, entropy_particles=None)
    planner.decide(belief, grasps=grasps)  # warm-up
    stability_s = best_time(lambda: expected_stability(belief, grasps, models), repeats)
    rss_before = peak_rss_mb()
    decision = planner.decide(belief, grasps=grasps)
    informative_s = best_time(lambda: planner.decide(belief, grasps=grasps), repeats)
    row = {"particles": num_particles, "grasps": len(grasps), "samples": num_samples, "expected_stability_s": stability_s,
           "informative_step_s": informative_s, "chosen_grasp": decision.grasp.to_dict(), "chosen_index": decision.index,
           "peak_memory_mb": peak_rss_mb(), "peak_memory_growth_mb": peak_rss_mb() - rss_before}
    # Where the informative step's time goes.
    from probgrasp.planning.expected import expected_entropy

    pred = predict_grasps(models, grasps, belief.poses, SENSOR_HEADS)
    row["profile_predict_s"] = best_time(lambda: predict_grasps(models, grasps, belief.poses, SENSOR_HEADS), repeats)
    row["profile_entropy_s"] = best_time(lambda: expected_entropy(belief, grasps, num_samples=num_samples, seed=seed, pred=pred), repeats)
    lookahead = make_planner("lookahead", num_samples=num_samples, seed=seed, next_grasps=next_grasps, entropy_particles=None)
    chosen = lookahead.decide(belief, grasps=grasps)
    row["lookahead_step_s"] = best_time(lambda: lookahead.decide(belief, grasps=grasps), repeats)
    row["lookahead_next_grasps"] = next_grasps
    row["lookahead_over_informative"] = row["lookahead_step_s"] / informative_s
    row["lookahead_mode"] = chosen.mode
    if next_sizes and lookahead_trials:
        row["next_grasps_effect"] = next_grasps_effect(models, num_particles, num_grasps, num_samples, list(next_sizes), seed, lookahead_trials)
    if subsample and num_particles > subsample:
        thin = make_planner("informative", tau=1.01, num_samples=num_samples, seed=seed, entropy_particles=subsample)
        row["subsampled_particles"] = subsample
        row["informative_step_subsampled_s"] = best_time(lambda: thin.decide(belief, grasps=grasps), repeats)
        row["subsample_accuracy"] = subsample_accuracy(models, num_particles, num_grasps, num_samples, subsample, seed, trials)
    if loop:
        start = time.perf_counter()
        loop_index, _ = per_grasp_loop(belief, models, grasps, num_samples, seed)
        row["per_grasp_loop_s"] = time.perf_counter() - start
        row["per_grasp_loop_chosen_index"] = loop_index
        row["decisions_agree"] = loop_index == decision.index
        row["ratio"] = row["per_grasp_loop_s"] / informative_s
    return row


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--particles", type=positive_int_list, default=[1000])
    parser.add_argument("--grasps", type=positive_int, default=200)
    parser.add_argument("--samples", type=positive_int, default=16)
    parser.add_argument("--object", type=object_name, default="box")
    parser.add_argument("--seed", type=nonnegative_int, default=0)
    parser.add_argument("--loop-max-particles", type=nonnegative_int, default=1000, help="run the slow loop baseline up to this many particles")
    parser.add_argument("--subsample", type=nonnegative_int, default=DEFAULT_ENTROPY_PARTICLES,
                        help="also time the informative step on a systematic subsample of this many particles (default: the planners' "
                             "default) and measure its accuracy (0: off)")
    parser.add_argument("--subsample-trials", type=positive_int, default=10, help="beliefs over which the subsample's accuracy is measured")
    parser.add_argument("--next-grasps-default", type=positive_int, default=40, help="the lookahead's second-step set size for its timing")
    parser.add_argument("--next-grasps", type=positive_int_list, default=[5, 10, 20, 40],
                        help="second-step set sizes whose choices are compared with all candidates as next grasps")
    parser.add_argument("--lookahead-trials", type=nonnegative_int, default=10, help="beliefs for the set-size comparison (0: off)")
    parser.add_argument("--repeats", type=positive_int, default=3, help="each batched timing is the best of this many runs")
    parser.add_argument("--out", type=output_dir, default=Path("logs/benchmark_planning"))
    args = parser.parse_args(argv)
    models = load_models(args.object)
    rows = []
    for n in args.particles:
        row = run(models, n, args.grasps, args.samples, args.seed, loop=n <= args.loop_max_particles, subsample=args.subsample,
                  trials=args.subsample_trials, next_grasps=args.next_grasps_default, next_sizes=tuple(args.next_grasps),
                  lookahead_trials=args.lookahead_trials if n == args.particles[0] else 0, repeats=args.repeats)
        rows.append(row)
        print(f"N={n} G={row['grasps']} K={args.samples}: stability {row['expected_stability_s'] * 1000:.0f} ms, informative step "
              f"{row['informative_step_s'] * 1000:.0f} ms (predict {row['profile_predict_s'] * 1000:.0f}, entropy "
              f"{row['profile_entropy_s'] * 1000:.0f})" + (f", loop {row['per_grasp_loop_s']:.1f} s, ratio {row['ratio']:.1f}, "
                                                           f"agree {row['decisions_agree']}" if "ratio" in row else "")
              + (f"; on {row['subsampled_particles']} particles {row['informative_step_subsampled_s'] * 1000:.0f} ms, same choice "
                 f"{row['subsample_accuracy']['same_choice_fraction']:.2f}, mean regret {row['subsample_accuracy']['mean_regret_nats']:.3f} nats (reseeded full: same "
                 f"{row['subsample_accuracy']['reseeded_same_choice_fraction']:.2f}, regret {row['subsample_accuracy']['reseeded_mean_regret_nats']:.3f})"
                 if "subsampled_particles" in row else "")
              + f"; lookahead step {row['lookahead_step_s'] * 1000:.0f} ms ({row['lookahead_over_informative']:.2f} x informative)")
        for size in row.get("next_grasps_effect", {}).get("by_size", []):
            print(f"  lookahead with {size['next_grasps']} next grasps: same choice as with all {row['grasps']} "
                  f"{size['same_choice_fraction']:.2f}, mean regret {size['mean_regret']:.4f}, max {size['max_regret']:.4f}")
    chunks = chunk_timings(models, args.particles[0], args.grasps, args.seed)
    print("sensor-head predictions by chunk size: " + ", ".join(f"{k}: {v * 1000:.0f} ms" for k, v in chunks.items()))
    report = {"object": args.object, "torch_threads": torch.get_num_threads(), "rows": rows, **rows[0], "prediction_by_chunk_size_s": chunks}
    print(f"wrote {write_json(args.out / 'benchmark_planning.json', report)}")
    return report


if __name__ == "__main__":
    main()
