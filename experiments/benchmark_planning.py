"""Time the planners' decisions, against an unbatched loop over candidates in the same run.

    python -m experiments.benchmark_planning --object box --particles 1000 --grasps 200 --samples 16 --out DIR

The belief has taken two simulated attempts, so every simulated update is conditioned on earlier
readings (``GraspLikelihood.next_attempt``). Timings are the best of ``--repeats``:

* ``stability_s``, ``informative_s`` (``tau = 1``: it explores unless a grasp is certain to hold), ``lookahead_s``: one
  decision each at the planners' defaults (expected entropy on a systematic subsample of
  ``DEFAULT_ENTROPY_PARTICLES`` particles);
* ``per_grasp_loop_s``: the informative decision's expected entropies one candidate at a time (a
  Python loop over candidates, each its own ``next_attempt`` and readings), from the same random
  numbers, and ``batched_s`` the same batched; their choices must agree (``loop_agrees``);
* ``subsample_accuracy``: the named approximation the planners use, the entropy on a subsample of
  particles: over ``--trials`` beliefs, how often its choice is the full computation's, and the
  regret (full expected entropy of the full choice minus that of the subsample's choice), beside
  the full computation's own Monte Carlo noise (another seed);
* ``readings_effect``: how many simulated readings per candidate make the explore choice
  stable: per size in ``--readings``, how often two independent sets of that many choose the
  same grasp, and the regret of the choice under 256 independent readings;
* ``next_grasps_effect``: the lookahead's second-step budget: agreement and regret of each size in
  ``--next-grasps`` against every candidate as a possible next grasp.

Writes ``OUT/benchmark_planning.json``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from experiments._args import object_name, output_dir, positive_int, positive_int_list
from probgrasp.belief import ParticleBelief
from probgrasp.gp.checkpoint import load_models
from probgrasp.gp.prediction import Readings
from probgrasp.io import write_json
from probgrasp.likelihood import likelihood_for
from probgrasp.planning import candidate_grasps, expected_entropy, make_planner
from probgrasp.planning.planners import DEFAULT_ENTROPY_PARTICLES, LookaheadPlanner
from probgrasp.pose import Grasp, GraspSet, Pose2D
from probgrasp.priors import large_uncertainty


def belief_after_attempts(likelihood, object_name: str, num_particles: int, seed: int, truth=(0.008, -0.005, 0.3)) -> ParticleBelief:
    """A belief that has taken two simulated attempts near the prior's mean."""
    from probgrasp.sim import GraspWorld

    belief = ParticleBelief.from_prior(large_uncertainty(), num_particles, seed=seed, models=likelihood)
    with GraspWorld(object_name, seed=seed) as world:
        for g in (Grasp(0.0, 0.0, 0.0), Grasp(0.004, -0.003, 0.25)):
            belief.update(g, Readings.from_result(world.execute(g, Pose2D(*truth))))
    return belief


def best_time(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def per_grasp_entropies(belief, grasps: GraspSet, num_samples: int, seed: int) -> torch.Tensor:
    """``expected_entropy`` one candidate at a time (same random numbers: a candidate's readings
    depend on the seed alone)."""
    return torch.cat([expected_entropy(belief, GraspSet(grasps.poses[i:i + 1], grasps.approach[i:i + 1]), num_samples=num_samples, seed=seed,
                                       max_particles=DEFAULT_ENTROPY_PARTICLES) for i in range(len(grasps))])


def subsample_accuracy(likelihood, object_name: str, num_particles: int, num_grasps: int, num_samples: int, trials: int) -> dict:
    """The entropy subsample's choices against the full computation's, beside the full
    computation's own Monte Carlo noise (the same computation with another seed)."""
    agree, regret, noise_agree, noise_regret = [], [], [], []
    for t in range(trials):
        belief = belief_after_attempts(likelihood, object_name, num_particles, seed=100 + t, truth=(0.01 * (t % 3 - 1), 0.006, 0.2 * t))
        grasps = candidate_grasps(belief, likelihood.grasp_types, num_grasps, seed=t)
        full = expected_entropy(belief, grasps, num_samples=num_samples, seed=t)
        sub = expected_entropy(belief, grasps, num_samples=num_samples, seed=t, max_particles=DEFAULT_ENTROPY_PARTICLES)
        other = expected_entropy(belief, grasps, num_samples=num_samples, seed=t + 1000)
        best = int(full.argmin())
        for choice, hits, losses in ((int(sub.argmin()), agree, regret), (int(other.argmin()), noise_agree, noise_regret)):
            hits.append(choice == best)
            losses.append(float(full[choice] - full[best]))
    mean = lambda v: float(sum(v) / len(v))  # noqa: E731
    return {"trials": trials, "subsample": DEFAULT_ENTROPY_PARTICLES, "agreement": mean(agree), "regret_nats": mean(regret),
            "full_other_seed_agreement": mean(noise_agree), "full_other_seed_regret_nats": mean(noise_regret)}


def readings_effect(likelihood, object_name: str, num_particles: int, num_grasps: int, sizes: list[int], trials: int,
                    reference_samples: int = 256) -> dict:
    """How many simulated readings make the explore choice stable: per size ``K`` in ``sizes``,
    over ``trials`` beliefs, how often the choice with ``K`` readings is the choice with ``K``
    other readings (another seed), and the regret of each under a reference of
    ``reference_samples`` independent readings (its expected entropy of the ``K`` choice minus
    that of its own best), on the planners' entropy subsample."""
    out = {str(k): {"agreement": [], "regret_nats": []} for k in sizes}
    for t in range(trials):
        belief = belief_after_attempts(likelihood, object_name, num_particles, seed=100 + t, truth=(0.01 * (t % 3 - 1), 0.006, 0.2 * t))
        grasps = candidate_grasps(belief, likelihood.grasp_types, num_grasps, seed=t)
        reference = expected_entropy(belief, grasps, num_samples=reference_samples, seed=t + 5000, max_particles=DEFAULT_ENTROPY_PARTICLES)
        for k in sizes:
            one = int(expected_entropy(belief, grasps, num_samples=k, seed=t, max_particles=DEFAULT_ENTROPY_PARTICLES).argmin())
            two = int(expected_entropy(belief, grasps, num_samples=k, seed=t + 1000, max_particles=DEFAULT_ENTROPY_PARTICLES).argmin())
            out[str(k)]["agreement"].append(one == two)
            out[str(k)]["regret_nats"].append(float(reference[one] - reference.min()))
    return {k: {name: float(sum(v) / len(v)) for name, v in row.items()} | {"trials": trials} for k, row in out.items()}


def next_grasps_effect(belief, grasps: GraspSet, sizes: list[int], num_samples: int) -> dict:
    """Lookahead choices with second-step sets of each size against every candidate as a next grasp."""
    reference = LookaheadPlanner(num_grasps=len(grasps), num_samples=num_samples, next_grasps=len(grasps))
    values, _ = reference.values(belief, None, grasps)
    best = int(values.argmax())
    out = {}
    for m in sizes:
        v, _ = LookaheadPlanner(num_grasps=len(grasps), num_samples=num_samples, next_grasps=m).values(belief, None, grasps)
        choice = int(v.argmax())
        out[str(m)] = {"agrees": choice == best, "regret": float(values[best] - values[choice])}
    return out


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--object", type=object_name, default="box")
    parser.add_argument("--particles", type=positive_int, default=1000)
    parser.add_argument("--grasps", type=positive_int, default=200)
    parser.add_argument("--samples", type=positive_int, default=16)
    parser.add_argument("--repeats", type=positive_int, default=3)
    parser.add_argument("--trials", type=positive_int, default=10, help="beliefs for subsample_accuracy")
    parser.add_argument("--next-grasps", type=positive_int_list, default=[10, 20, 40, 80])
    parser.add_argument("--readings", type=positive_int_list, default=[8, 16, 32, 64], help="simulated readings per candidate for readings_effect")
    parser.add_argument("--out", type=output_dir, default=Path("logs/benchmark_planning"))
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    likelihood = likelihood_for(load_models(args.object))
    belief = belief_after_attempts(likelihood, args.object, args.particles, seed=0)
    grasps = candidate_grasps(belief, likelihood.grasp_types, args.grasps, seed=0)
    report = {"object": args.object, "particles": args.particles, "grasps": args.grasps, "samples": args.samples, "torch_threads": 1}
    for name, spec in (("stability", "stability"), ("informative", "informative@tau=1"), ("lookahead", "lookahead")):
        planner = make_planner(spec, num_grasps=args.grasps, num_samples=args.samples)
        report[f"{name}_s"] = best_time(lambda: planner.decide(belief, grasps=grasps), args.repeats)
    batched = lambda: expected_entropy(belief, grasps, num_samples=args.samples, seed=0, max_particles=DEFAULT_ENTROPY_PARTICLES)  # noqa: E731
    report["batched_s"] = best_time(batched, args.repeats)
    start = time.perf_counter()
    looped = per_grasp_entropies(belief, grasps, args.samples, seed=0)
    report["per_grasp_loop_s"] = time.perf_counter() - start
    report["loop_speedup"] = report["per_grasp_loop_s"] / report["batched_s"]
    report["loop_agrees"] = int(looped.argmin()) == int(batched().argmin())
    report["loop_max_entropy_difference"] = float((looped - batched()).abs().max())
    report["subsample_accuracy"] = subsample_accuracy(likelihood, args.object, args.particles, min(args.grasps, 100), args.samples, args.trials)
    report["readings_effect"] = readings_effect(likelihood, args.object, args.particles, min(args.grasps, 100), args.readings, args.trials)
    report["next_grasps_effect"] = next_grasps_effect(belief, GraspSet(grasps.poses[:80], grasps.approach[:80]), args.next_grasps, args.samples)
    write_json(args.out / "benchmark_planning.json", report)
    print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in report.items() if not isinstance(v, dict)})
    return report


if __name__ == "__main__":
    main()
