"""Along which axis, and in which reading, does the likelihood claim more than the simulator backs?

    python -m experiments.sandwich_sites --objects box,cylinder,mug --out logs/sandwich_sites

For each object and grasp type, on the held-out split of its training grasps (the split the
learning rate is estimated on, ``probgrasp.gp.training.refit_constants``), the ratio of the
score's variance to the curvature, ``J_aa / H_aa``, per axis of the relative pose, for each site
of an attempt (the approach stop, the fingers given it, the shake outcome) and for all of them
(``probgrasp.gp.tempering.sandwich_by_site``), and per axis the correlation of the approach
site's score with the fingers'. A correct model has ratios of 1. One learning rate per site
could only help if the axes' excess sat in different sites. Writes ``OUT/sandwich_sites.json``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from experiments._args import choice_list, output_dir
from probgrasp.io import write_json

OBJECTS = ("box", "cylinder", "mug")


def held_out(models, approach: str, k: int, directory: Path | None = None):
    """The held-out split of ``approach``'s training grasps, as ``refit_constants`` draws it, from
    the data beside the checkpoint in ``directory`` (default: the object's shipped or user one)."""
    from probgrasp.gp.checkpoint import checkpoint_path
    from probgrasp.gp.dataset import GraspDataset
    from probgrasp.gp.training import split

    meta = models.metadata
    directory = checkpoint_path(models.object_name).parent if directory is None else directory
    data = GraspDataset.load(directory / meta["data"][approach]["file"])
    return split(data, int(meta.get("seed", 0)) + k)[1]


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--objects", type=choice_list(OBJECTS), default=list(OBJECTS))
    parser.add_argument("--out", type=output_dir, default=Path("logs/sandwich_sites"))
    args = parser.parse_args(argv)
    from probgrasp.gp.checkpoint import load_models
    from probgrasp.gp.tempering import sandwich_by_site
    from probgrasp.sensing import SITES

    rows = []
    for name in args.objects:
        models = load_models(name)
        for k, (approach, type_models) in enumerate(models.types.items()):
            row = {"object": name, "approach": approach, **sandwich_by_site(type_models, held_out(models, approach, k))}
            rows.append(row)
            ratios = "; ".join(f"{site} " + " ".join(f"{a} {v:.2f}" for a, v in zip(row["axes"], row["ratio"][site])) for site in SITES + ("all",))
            corr = " ".join(f"{a} {v:+.2f}" for a, v in zip(row["axes"], row["approach_fingers_score_correlation"]))
            print(f"{name} {approach} ({row['grasps']} held-out grasps): J/H {ratios}; approach-fingers score correlation {corr}")
    report = {"rows": rows}
    print(f"wrote {write_json(args.out / 'sandwich_sites.json', report)}")
    return report


if __name__ == "__main__":
    main()
