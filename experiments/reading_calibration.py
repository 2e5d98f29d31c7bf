"""Which reading makes the belief overconfident? Calibration of one attempt, reading by reading.

    python -m experiments.reading_calibration --object box --truths 200 --out logs/reading_calibration

The first grasp of the ``stability`` planner on the large-uncertainty prior is the same for every
true pose (the prior is). It is simulated at ``--truths`` true poses drawn from the prior; for each,
the posterior of the prior's ``--particles`` draws is computed by importance sampling (exact in
the limit: one attempt needs no MCMC) from the full likelihood and from each part of it alone
(the approach stop, each finger, the palm pad, the shake outcome) and the coverage of the 90%
central interval at the truth is reported per axis. A part whose posterior alone holds the
truth less than 90% of the time says more than the simulator backs. The parts are scored at
the GPs' point predictions, untempered and without the pose offset (``SensorParams.offset_scale``
couples the parts, so they have no separate density under it): a diagnostic of the GPs, not of
the belief's likelihood. Writes ``OUT/reading_calibration.json``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import torch

from experiments._args import object_name, output_dir, positive_int
from probgrasp.io import write_json

PARTS = {"all": ("approach", "f1", "f2", "f3", "palm", "stable"), "approach": ("approach",), "f1+f2": ("f1", "f2"), "f3": ("f3",),
         "fingers": ("f1", "f2", "f3"), "palm": ("palm",), "stable": ("stable",)}


def coverage90(weights: torch.Tensor, particles: torch.Tensor, truths: torch.Tensor, symmetry: int) -> dict:
    """Fraction of truths inside the posterior's 90% central interval, per axis; ``weights
    (T, N)``, ``particles (N, 3)``, ``truths (T, 3)``; theta modulo the symmetry about each
    posterior's circular mean (not reported for full symmetry)."""
    out = {}
    for axis, name in enumerate(("x", "y", "theta")):
        values, truth = particles[None, :, axis], truths[:, axis, None]
        if axis == 2:
            if symmetry == 0:
                continue
            k = symmetry
            centre = torch.atan2((weights * torch.sin(k * particles[:, 2])).sum(1), (weights * torch.cos(k * particles[:, 2])).sum(1))[:, None]
            values = torch.remainder(k * particles[None, :, 2] - centre + math.pi, 2 * math.pi)
            truth = torch.remainder(k * truths[:, 2, None] - centre + math.pi, 2 * math.pi)
        u = (weights * (values < truth)).sum(1)
        out[name] = float(((u >= 0.05) & (u <= 0.95)).double().mean())
    return out


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--object", type=object_name, default="box")
    parser.add_argument("--truths", type=positive_int, default=200)
    parser.add_argument("--particles", type=positive_int, default=20000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=output_dir, default=Path("logs/reading_calibration"))
    args = parser.parse_args(argv)

    from probgrasp import model as gm
    from probgrasp import sensing
    from probgrasp.belief import ParticleBelief
    from probgrasp.gp.checkpoint import load_models
    from probgrasp.gp.prediction import Readings
    from probgrasp.planning import make_planner
    from probgrasp.pose import Pose2D
    from probgrasp.priors import large_uncertainty
    from probgrasp.sim import GraspWorld

    models = load_models(args.object)
    prior = large_uncertainty()
    grasp = make_planner("stability", num_grasps=60, seed=args.seed).decide(ParticleBelief.from_prior(prior, 2000, seed=args.seed, models=models),
                                                                             models).grasp
    drawn = gm.sample_prior(prior, args.truths, seed=args.seed + 1)
    truths = torch.stack([drawn[k] for k in ("x", "y", "theta")], -1)
    with GraspWorld(args.object, seed=args.seed) as world:
        results = [world.execute(grasp, Pose2D(*t.tolist())) for t in truths]
    drawn = gm.sample_prior(prior, args.particles, seed=args.seed + 2)
    particles = torch.stack([drawn[k] for k in ("x", "y", "theta")], -1)
    pred = models.predict(grasp.relative(Pose2D.from_tensor(particles)).as_tensor(), grasp.approach)
    terms = {k: [] for k in ("approach", "f1", "f2", "f3", "palm", "stable")}
    for result in results:
        z = Readings.from_result(result)
        terms["approach"].append(sensing.approach_log_prob(pred, z.approach))
        fingers = sensing.finger_log_probs(pred, z.joint_angles, z.pads)  # not conditioned on the approach
        for f in range(3):
            terms[f"f{f + 1}"].append(fingers[:, f])
        terms["palm"].append(sensing.bernoulli_log_prob(z.pads[0], pred.pad_prob[:, 0]))
        terms["stable"].append(sensing.bernoulli_log_prob(z.stable, pred.stable_prob))
    terms = {k: torch.stack(v) for k, v in terms.items()}  # (T, N)
    touched = torch.tensor([r.touched for r in results])
    rows = {}
    for name, parts in PARTS.items():
        weights = torch.softmax(sum(terms[k] for k in parts), 1)
        rows[name] = {"coverage90": coverage90(weights, particles, truths, models.symmetry),
                      "coverage90_touched": coverage90(weights[touched], particles, truths[touched], models.symmetry),
                      "min_ess": float((1 / (weights**2).sum(1)).min())}
    report = {"object": args.object, "grasp": grasp.to_dict(), "truths": args.truths, "particles": args.particles,
              "touched_fraction": float(touched.double().mean()), "parts": rows,
              "note": "fingers here are not conditioned on the approach stop (approach_beta): each part alone"}
    for name, row in rows.items():
        print(f"{name:9s} " + "  ".join(f"{axis} {v:.2f}" for axis, v in row["coverage90"].items()) + f"   (min ESS {row['min_ess']:.0f})")
    print(f"wrote {write_json(args.out / 'reading_calibration.json', report)}")
    return report


if __name__ == "__main__":
    main()
