"""Time one belief update with rejuvenation (shipped box models).

    python -m experiments.benchmark_belief --out logs/benchmark_belief [--particles 1000,10000]

The update reweights by one real simulated attempt and then, forced (ESS threshold 1), resamples
and runs the MH moves, so every figure includes rejuvenation. Each update meets its readings for
the first time, so it includes the search for the peak of their likelihood (``probgrasp.stretch``,
the box's models are stretched), which is also timed alone. Baselines in the same run: the
reweighting alone, the peak already known, and the same update with the stretch removed.
Then the bridged update (``BeliefConfig.bridging``): the shipped cylinder's models, whose beliefs
bridge by default, on one simulated side grasp from the same prior with the default ESS
threshold, against the same update unbridged (``bridging=False``) in the same run.
Writes ``OUT/benchmark_belief.json``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from experiments._args import output_dir, positive_int, positive_int_list
from probgrasp import model as gm
from probgrasp import sensing, stretch
from probgrasp.belief import BeliefConfig, ParticleBelief
from probgrasp.gp.checkpoint import load_models
from probgrasp.gp.prediction import Readings
from probgrasp.io import write_json
from probgrasp.pose import Grasp, Pose2D
from probgrasp.priors import large_uncertainty


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=output_dir, default=Path("logs/benchmark_belief"))
    parser.add_argument("--particles", type=positive_int_list, default=[1000, 10000])
    parser.add_argument("--repeats", type=positive_int, default=5)
    args = parser.parse_args(argv)
    from probgrasp.sim import GraspWorld

    from experiments.stretch_by_coverage import set_stretch

    models, unstretched = load_models("box"), load_models("box")
    set_stretch(unstretched, {t: [1.0, 1.0, 1.0] for t in unstretched.types})  # all ones: removed
    grasp = Grasp(0.0, 0.0, 0.0)
    with GraspWorld("box") as world:
        readings = Readings.from_result(world.execute(grasp, Pose2D(0.01, 0.008, 0.2)))
    report = {"object": "box", "torch_threads": torch.get_num_threads(), "mcmc_steps": BeliefConfig().mcmc_steps, "runs": []}
    peak_search = []
    for _ in range(args.repeats):
        start = time.perf_counter()
        stretch.find_peak(lambda q: sensing.log_prob(gm.predict_for_likelihood(models, q, "side", gm.LIKELIHOOD_HEADS), readings), models.symmetry)
        peak_search.append(time.perf_counter() - start)
    report["peak_search_s"] = sorted(peak_search)[len(peak_search) // 2]
    report["stretched"] = models.stretch("side") is not None
    for n in args.particles:
        full, reweight, plain_full, acceptance = [], [], [], []
        for r in range(args.repeats):
            belief = ParticleBelief.from_prior(large_uncertainty(), n, seed=r, models=models, config=BeliefConfig(ess_threshold=1.0))
            gm.forget_peaks(models)  # as an episode's update on new readings
            start = time.perf_counter()
            info = belief.update(grasp, readings)
            full.append(time.perf_counter() - start)
            acceptance.append(info.acceptance)
            plain = ParticleBelief.from_prior(large_uncertainty(), n, seed=r, models=models, config=BeliefConfig(ess_threshold=0.0))
            start = time.perf_counter()
            plain.update(grasp, readings)
            reweight.append(time.perf_counter() - start)
            belief = ParticleBelief.from_prior(large_uncertainty(), n, seed=r, models=unstretched, config=BeliefConfig(ess_threshold=1.0))
            start = time.perf_counter()
            belief.update(grasp, readings)
            plain_full.append(time.perf_counter() - start)
        row = {"num_particles": n, "update_with_rejuvenation_s": sorted(full)[len(full) // 2], "reweight_only_s": sorted(reweight)[len(reweight) // 2],
               "unstretched_update_s": sorted(plain_full)[len(plain_full) // 2], "acceptance": sum(acceptance) / len(acceptance)}
        row["rejuvenation_overhead_ratio"] = row["update_with_rejuvenation_s"] / row["reweight_only_s"]
        row["stretch_ratio"] = row["update_with_rejuvenation_s"] / row["unstretched_update_s"]
        report["runs"].append(row)
        print(f"N={n}: update with rejuvenation {row['update_with_rejuvenation_s'] * 1000:.1f} ms (median of {args.repeats}), "
              f"reweight only {row['reweight_only_s'] * 1000:.1f} ms, unstretched {row['unstretched_update_s'] * 1000:.1f} ms "
              f"({row['stretch_ratio']:.2f} x), acceptance {row['acceptance']:.2f}")
    print(f"peak search for one attempt's readings: {report['peak_search_s'] * 1000:.1f} ms (median of {args.repeats})")
    report["bridged"] = bridged_rows(args.particles, args.repeats, GraspWorld)
    print(f"wrote {write_json(args.out / 'benchmark_belief.json', report)}")
    return report


def bridged_rows(particles: list[int], repeats: int, world_cls) -> dict:
    """The cylinder's first update, bridged as its models ask and unbridged, median seconds of
    ``repeats`` per particle count, with the number of powers the bridged one took."""
    models = load_models("cylinder")
    grasp = Grasp(0.0, 0.0, 0.0)
    with world_cls("cylinder") as world:
        readings = Readings.from_result(world.execute(grasp, Pose2D(0.01, 0.008, 0.0)))
    out = {"object": "cylinder", "models_bridged": models.bridged, "runs": []}
    for n in particles:
        times = {True: [], False: []}
        bridges = []
        for r in range(repeats):
            for bridging in (True, False):
                belief = ParticleBelief.from_prior(large_uncertainty(), n, seed=r, models=models,
                                                   config=BeliefConfig(bridging=None if bridging else False))
                gm.forget_peaks(models)  # new readings for both
                start = time.perf_counter()
                info = belief.update(grasp, readings)
                times[bridging].append(time.perf_counter() - start)
                if bridging:
                    bridges.append(info.bridges)
        median = {k: sorted(v)[len(v) // 2] for k, v in times.items()}
        row = {"num_particles": n, "bridged_update_s": median[True], "unbridged_update_s": median[False],
               "bridged_ratio": median[True] / median[False], "bridges": sorted(bridges)[len(bridges) // 2]}
        out["runs"].append(row)
        print(f"cylinder N={n}: bridged update {row['bridged_update_s'] * 1000:.1f} ms ({row['bridges']} powers, median of {repeats}), "
              f"unbridged {row['unbridged_update_s'] * 1000:.1f} ms ({row['bridged_ratio']:.2f} x)")
    return out


if __name__ == "__main__":
    main()
