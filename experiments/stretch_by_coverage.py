"""The likelihood's stretch along the hand frame's axes chosen by coverage against the simulator.

    python -m experiments.stretch_by_coverage --runs logs/calibration/calibration.json --fit-runs 200 \\
        --objects box --out logs/stretch_by_coverage/box --write-models logs/stretch_by_coverage/models

One learning rate per grasp type widens every axis of the pose alike, and the calibration says
the belief is too narrow along some axes and too wide along others at once (the box: y too
narrow after every attempt, x too wide). ``SensorParams.stretch`` widens (or sharpens) the
likelihood of an attempt that touched along each hand-frame axis about its peak
(``probgrasp.stretch``: the curvature adjustment of Chandler and Bate 2007, the power ``w`` kept
for the likelihood's size). This chooses one stretch per object and axis (x, y, theta; both grasp
types alike, or with ``--per-type`` one per grasp type) by coverage, as
``experiments.rate_by_coverage`` chooses the rate: the generalised-
posterior calibration of Syring and Martin (2019, Biometrika 106), whose stochastic-approximation
step is taken here on the scale of a Gaussian interval. Starting from no stretch, each iteration
replays the first ``--fit-runs`` runs of the object through the belief (``calibration_replay``:
the same grasps, readings, prior, particles and seed) and multiplies each axis's stretch by

    exp(mean over attempts 1-3 and the 90% and 50% intervals of log(z_nominal / z_achieved)),
    z = Phi^-1((1 + coverage) / 2),

the factor by which a Gaussian interval's half-width would have to grow to hold the truth as
often as it says (clipped to ``[1 / MAX_STEP, MAX_STEP]``). With ``--per-type`` each grasp type's
step reads the coverage after the attempts of that type only (the runs whose attempt ``t`` was of
that type, per attempt and level, weighted by their number; groups under ``MIN_GROUP`` runs are
left out, and a type no group reaches keeps its stretch). ``--step-axes x,y`` steps those axes
only, the others held. By default each axis's step reads that axis's coverage in the world
frame while the stretch acts along the hand frame's axes: where the grasps run at psi near 90
degrees, as most of the mug's do, a step on the hand's x moves the world's y (README calibration
step 13). ``--frame hand`` reads each attempt's x and y coverage along its own grasp's axes
instead (the posterior CDF at the truth of the projections on the approach and across it;
``calibration.hand_pit``); the per-type tables are then the hand frame's too, and the loss that
chooses the iterate stays the world frame's, the calibration's criterion. ``--step-types top`` (implies
``--per-type``) starts every type from the stretch the models already have and steps only the
types named, the others held. ``--by-outcome`` (implies ``--per-type``) fits one stretch per type
and outcome of a touch (``probgrasp.stretch.STRETCH_OUTCOMES``: the shake test failed, it held),
each stepped by the coverage after the attempts of that type and outcome (a miss steers none).
``--bridging`` replays bridged beliefs (``BeliefConfig.bridging``), for models meant to be read
by them, ``--no-bridging`` unbridged ones, neither as the models were calibrated
(``LearnedGraspModels.bridged``); the written models record which (``--write-models``). The iterate with the smallest loss of
``rate_by_coverage`` (squared distance of both intervals' coverage from nominal, summed over
attempts and axes) is chosen; no stretch (the iterate 0) competes. The runs after the first
``--fit-runs`` are not used, so that they judge the choice (``calibration_replay --models-dir DIR
--skip N``), and so does a full calibration run, whose planner chooses its own grasps.

The peak of each attempt's likelihood depends on the readings only, so it is found once and
reused by every iteration. Writes ``OUT/stretch_by_coverage.json`` (every iterate's stretch,
coverage and loss; the choice) and, with ``--write-models DIR``, a copy of the object's models
with the chosen stretch at ``DIR/<object>/`` (the command in the sidecar's ``stretch_command``).
"""

from __future__ import annotations

import argparse
import math
import shutil
from pathlib import Path

from experiments._args import choice_list, output_dir, positive_int
from experiments.calibration import checkpoints_for, recorded_runs
from experiments.rate_by_coverage import LEVELS
from probgrasp.io import write_json
from probgrasp.stretch import STRETCH_OUTCOMES

AXES = ("x", "y", "theta")
MAX_STEP = 2.0
MIN_GROUP = 20  # runs: a (type, attempt) group smaller than this does not steer its type's stretch


def coverage_table(replayed: list[dict], axes: tuple[str, ...]) -> dict:
    """``{level: [[coverage per axis] per attempt]}`` of replayed runs (one object)."""
    from experiments.calibration import summarise

    attempts = len(replayed[0]["attempts_log"])
    rows = {(r["attempt"], r["axis"]): r for r in summarise(replayed, attempts)}
    return {level: [[rows[(t + 1, a)][level] for a in axes] for t in range(attempts)] for level in LEVELS}


def coverage_loss(table: dict) -> float:
    return float(sum((c - nominal) ** 2 for level, (_, _, nominal) in LEVELS.items() for row in table[level] for c in row))


def step_factors(table: dict, weights: list[int] | None = None) -> list[float]:
    """Per axis, the multiplicative step of the module docstring; ``weights`` (one per attempt,
    default equal) weight the attempts' rows."""
    from scipy.stats import norm

    weights = weights or [1] * len(table["coverage90"])
    factors = []
    for a in range(len(table["coverage90"][0])):
        total = norm_sum = 0.0
        for level, (_, _, nominal) in LEVELS.items():
            for row, weight in zip(table[level], weights):
                achieved = min(max(row[a], 0.02), 0.995)
                total += weight * math.log(norm.ppf((1 + nominal) / 2) / norm.ppf((1 + achieved) / 2))
                norm_sum += weight
        factors.append(min(max(math.exp(total / norm_sum), 1 / MAX_STEP), MAX_STEP))
    return factors


def type_coverage(replayed: list[dict], axes: tuple[str, ...], grasp_type: str, outcome: str | None = None) -> tuple[dict, list[int]]:
    """The ``coverage_table`` of the attempts of ``grasp_type`` only (per attempt, the runs whose
    attempt was of that type, and with ``outcome``, one of ``STRETCH_OUTCOMES``, whose attempt
    touched and ended so) and each attempt's number of such runs; a group under ``MIN_GROUP``
    runs counts 0, so that it does not steer the step (an empty group's row is the nominal)."""
    def chosen(attempt: dict) -> bool:
        return attempt["grasp"]["approach"] == grasp_type and (outcome is None or (attempt["touched"] and STRETCH_OUTCOMES[int(attempt["stable"])] == outcome))

    table = {level: [] for level in LEVELS}
    counts = []
    for t in range(len(replayed[0]["attempts_log"])):
        pits = [r["attempts_log"][t]["pit"] for r in replayed if chosen(r["attempts_log"][t])]
        counts.append(len(pits) if len(pits) >= MIN_GROUP else 0)
        for level, (lo, hi, nominal) in LEVELS.items():
            table[level].append([sum(lo <= p[a] <= hi for p in pits) / len(pits) if pits else nominal for a in axes])
    return table, counts


def in_hand_frame(replayed: list[dict]) -> list[dict]:
    """``replayed`` with each attempt's x and y PIT read along that attempt's grasp's axes
    (``hand_pit``), the heading's kept."""
    return [{**r, "attempts_log": [{**a, "pit": {**a["pit"], **a["hand_pit"]}} for a in r["attempts_log"]]} for r in replayed]


def set_stretch(models, stretch: dict) -> None:
    """Each grasp type of ``models`` stretched by ``stretch[type]``: ``(x, y, theta)``, or per
    outcome ``{"failed": (x, y, theta), "held": ...}`` (a ``(2, 3)`` stretch); all ones: removed."""
    import torch

    for grasp_type, type_models in models.types.items():
        stretch_of_type = stretch[grasp_type]
        rows = [stretch_of_type[o] for o in STRETCH_OUTCOMES] if isinstance(stretch_of_type, dict) else stretch_of_type
        if all(s == 1.0 for s in torch.tensor(rows).flatten().tolist()):
            type_models.constants.pop("stretch", None)
        else:
            type_models.constants["stretch"] = torch.tensor(rows, dtype=torch.float64)
        type_models.refresh()


def per_outcome(stretch: list) -> dict[str, list[float]]:
    """A type's stretch per outcome: a ``(2, 3)`` one's rows, a ``(3,)`` one's for both."""
    return {o: list(stretch[i]) if isinstance(stretch[0], list) else list(stretch) for i, o in enumerate(STRETCH_OUTCOMES)}


def fit_object(models, runs: list[dict], iterations: int, per_type: bool = False, step_types: list[str] | None = None,
               step_axes: list[str] | None = None, frame: str = "world", outcomes: bool = False, bridging: bool | None = None,
               progress: bool = True) -> dict:
    """The iterations of the module docstring on one object's ``runs``; returns every iterate
    and the chosen stretch (``chosen``: x, y, theta; with ``per_type``, ``chosen_by_type``: per
    grasp type, and ``chosen`` is absent). ``step_types`` (per type only): start from the
    models' own stretch and step these types alone. ``step_axes``: step these axes alone, the
    others held at 1 (or, with ``step_types``, at the models' own stretch). ``frame="hand"``: each
    step reads x and y along each attempt's own grasp's axes (``in_hand_frame``; its table is the
    iterate's ``coverage_hand``), the loss still the world frame's. ``outcomes`` (per type only):
    one stretch per type and outcome of a touch (``STRETCH_OUTCOMES``), each stepped by the
    coverage after the attempts of that type and outcome (``chosen_by_type``'s entries are then
    ``{outcome: (x, y, theta)}``). ``bridging``: the replayed beliefs take each update in
    likelihood powers (``BeliefConfig.bridging``; None: as ``models`` ask)."""
    from tqdm import tqdm

    from experiments.calibration_replay import replay_run

    axes = AXES if models.symmetry >= 1 else AXES[:2]
    own = {t: [1.0, 1.0, 1.0] if models.stretch(t) is None else models.stretch(t).tolist() for t in models.types}
    stretch = own if step_types is not None else {t: [1.0, 1.0, 1.0] for t in models.types}
    if outcomes:
        stretch = {t: per_outcome(s) for t, s in stretch.items()}
    elif step_types is not None and any(isinstance(s[0], list) for s in stretch.values()):
        raise ValueError(f"{models.object_name}'s models have a stretch per outcome: step them with --by-outcome")
    held = [step_axes is not None and a not in step_axes for a in axes]

    def stepped(factors: list[float]) -> list[float]:
        return [1.0 if h else f for f, h in zip(factors, held)]

    def step(current: list[float], type_table: dict, counts: list[int]) -> list[float]:
        return [s * f for s, f in zip(current, stepped(step_factors(type_table, counts)))] + current[len(axes):]

    history = []
    for k in range(iterations + 1):
        set_stretch(models, stretch)
        replayed = [replay_run(run, models, bridging) for run in tqdm(runs, desc=f"{models.object_name} iterate {k}", disable=not progress)]
        table = coverage_table(replayed, axes)
        entry = {"iterate": k, "coverage": table, "loss": coverage_loss(table)}
        if frame == "hand":
            replayed = in_hand_frame(replayed)
            entry["coverage_hand"] = step_table = coverage_table(replayed, axes)
        else:
            step_table = table
        if per_type and outcomes:
            entry["stretch_by_type"] = {t: {o: list(v) for o, v in s.items()} for t, s in stretch.items()}
            for t in stretch:
                for o in STRETCH_OUTCOMES:
                    type_table, counts = type_coverage(replayed, axes, t, o)
                    entry.setdefault("coverage_by_type", {}).setdefault(t, {})[o] = {**type_table, "runs": counts}
                    if any(counts) and (step_types is None or t in step_types):
                        stretch[t][o] = step(stretch[t][o], type_table, counts)
        elif per_type:
            entry["stretch_by_type"] = {t: list(s) for t, s in stretch.items()}
            for t in stretch:
                type_table, counts = type_coverage(replayed, axes, t)
                entry.setdefault("coverage_by_type", {})[t] = {**type_table, "runs": counts}
                if any(counts) and (step_types is None or t in step_types):
                    stretch[t] = step(stretch[t], type_table, counts)
        else:
            entry["stretch"] = list(stretch[next(iter(stretch))])
            factors = stepped(step_factors(step_table))
            stretch = {t: [s * f for s, f in zip(entry["stretch"], factors)] + entry["stretch"][len(factors):] for t in stretch}
        history.append(entry)
    best = min(history, key=lambda h: h["loss"])
    set_stretch(models, best["stretch_by_type"] if per_type else {t: best["stretch"] for t in models.types})
    chosen = {"chosen_by_type": best["stretch_by_type"]} if per_type else {"chosen": best["stretch"]}
    return {"object": models.object_name, "runs": len(runs), "axes": list(axes), "iterates": history, **chosen,
            "chosen_iterate": best["iterate"], "loss_chosen": best["loss"], "loss_first": history[0]["loss"]}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=Path, default=Path("logs/calibration/calibration.json"), help="an experiments.calibration JSON")
    parser.add_argument("--fit-runs", type=positive_int, default=200, help="fit on each object's first N runs (the rest stay out)")
    parser.add_argument("--iterations", type=positive_int, default=3, help="steps after the unstretched replay")
    parser.add_argument("--per-type", action="store_true", help="one stretch per grasp type, each stepped by its own attempts' coverage")
    parser.add_argument("--step-types", type=choice_list(("side", "top")), default=None,
                        help="per type, from the models' own stretch, stepping only these types")
    parser.add_argument("--step-axes", type=choice_list(AXES), default=None, help="step only these axes, the others held")
    parser.add_argument("--by-outcome", action="store_true",
                        help="per type (implied), one stretch for touches whose shake test failed and one for those that held")
    parser.add_argument("--frame", choices=("world", "hand"), default="world",
                        help="read the step's x and y coverage in the world frame or along each attempt's grasp")
    parser.add_argument("--objects", type=choice_list(("box", "cylinder", "mug")), default=None, help="only these objects' runs")
    parser.add_argument("--out", type=output_dir, default=Path("logs/stretch_by_coverage"))
    parser.add_argument("--models-dir", type=Path, default=None, metavar="DIR",
                        help="start from the models at DIR/<object>/models.pt (default: the shipped ones)")
    parser.add_argument("--write-models", type=Path, default=None, metavar="DIR",
                        help="write each object's models with the chosen stretch to DIR/<object>/")
    parser.add_argument("--bridging", action=argparse.BooleanOptionalAction, default=None,
                        help="replay bridged beliefs, or unbridged ones (BeliefConfig.bridging; default: as the models were calibrated)")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    runs = recorded_runs(parser, args.runs)
    import torch

    from probgrasp.gp.checkpoint import load_models, resave_models
    from probgrasp.gp.training import set_belief_settings

    paths = checkpoints_for(parser, runs, args.models_dir, args.objects, args.runs)
    torch.set_num_threads(1)
    results = {}
    for obj, path in paths.items():
        mine = [r for r in runs if r["object"] == obj][:args.fit_runs]  # file order, as calibration_replay --skip
        models = load_models(path, expected_object=obj)
        result = results[obj] = fit_object(models, mine, args.iterations, per_type=args.per_type or args.step_types is not None or args.by_outcome,
                                           step_types=args.step_types, step_axes=args.step_axes, frame=args.frame, outcomes=args.by_outcome,
                                           bridging=args.bridging, progress=not args.quiet)
        chosen = result.get("chosen_by_type", {"all types": result.get("chosen")})
        flat = {f"{t} {o}".strip(): v for t, per in chosen.items() for o, v in (per.items() if isinstance(per, dict) else [("", per)])}
        print(f"{obj}: stretch " + "; ".join(f"{t} " + ", ".join(f"{a} {s:.3f}" for a, s in zip(AXES, v)) for t, v in flat.items())
              + f" (iterate {result['chosen_iterate']}); coverage loss on {len(mine)} runs {result['loss_first']:.4f} -> {result['loss_chosen']:.4f}")
        if args.write_models is not None:
            out_dir = args.write_models / obj
            shutil.copytree(path.parent, out_dir, dirs_exist_ok=True)
            meta = dict(models.metadata)
            meta["stretch_command"] = (f"python -m experiments.stretch_by_coverage --runs {args.runs} --fit-runs {args.fit_runs} "
                                       f"--iterations {args.iterations}{' --per-type' if args.per_type else ''}{' --by-outcome' if args.by_outcome else ''}"
                                       + ("" if args.step_types is None else f" --step-types {','.join(args.step_types)}")
                                       + ("" if args.step_axes is None else f" --step-axes {','.join(args.step_axes)}")
                                       + ("" if args.frame == "world" else f" --frame {args.frame}") + {True: " --bridging", False: " --no-bridging", None: ""}[args.bridging] + f" --objects {obj}"
                                       + ("" if args.models_dir is None else f" --models-dir {args.models_dir}")
                                       + f" --out {args.out} --write-models {args.write_models}")
            set_belief_settings(meta, models.bridged if args.bridging is None else args.bridging)
            if args.step_types is not None and models.metadata.get("stretch_command"):  # stepped from that stretch: both commands rebuild it
                meta["stretch_command"] = f"{models.metadata['stretch_command']} && {meta['stretch_command']}"
            print(f"wrote {resave_models(models, out_dir / 'models.pt', meta)}")
    report = {"runs": str(args.runs), "models_dir": None if args.models_dir is None else str(args.models_dir), "fit_runs": args.fit_runs,
              "iterations": args.iterations, "per_type": args.per_type, "step_types": args.step_types, "step_axes": args.step_axes, "frame": args.frame, "by_outcome": args.by_outcome, "bridging": args.bridging, "objects": results}
    print(f"wrote {write_json(args.out / 'stretch_by_coverage.json', report)}")
    return report


if __name__ == "__main__":
    main()
