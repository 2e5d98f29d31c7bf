"""Running and reading a study: every planner on the same true poses, compared with intervals.

    python docs/tutorials/study.py [--tiny]

The same as ``python -m experiments.sequential_grasping ...`` or ``probgrasp study ...`` (one
set of options): here it is run in-process, then its ``results.json`` is read back.
"""

import json
import sys
from pathlib import Path

from probgrasp.study import main as study

TINY = "--tiny" in sys.argv
out = Path("logs/tutorials/study")
if TINY:  # the test suite's size: 2 trials, 2 attempts, 150 particles, stability and informative on the box
    args = ["--preset", "tiny", "--workers", "1", "--record-trials", "0"]
else:     # a small study: 20 trials per row, about 15 minutes on 2 cores
    args = ["--objects", "box", "--uncertainty", "large", "--methods", "stability,informative,hybrid", "--trials", "20",
            "--attempts", "3", "--particles", "300", "--grasps", "60", "--workers", "2"]
study(args + ["--out", str(out), "--seed", "0", "--quiet"])

results = json.loads((out / "results.json").read_text())
config = results["config"]
print(f"{config['trials']} trials per row, {config['attempts']} attempts, {config['particles']} particles, seed {config['seed']}")

# rows: one per (object, uncertainty, method): success by attempt with 95% Wilson intervals.
for row in results["rows"]:
    cells = ", ".join(f"{p:.2f} [{lo:.2f}, {hi:.2f}]" for p, (lo, hi) in zip(row["success_by_attempt"], row["success_ci"]))
    print(f"{row['object']:8s} {row['uncertainty']:6s} {row['method']:12s} success by attempt: {cells}; "
          f"mean attempts {row['mean_attempts']:.2f}; explored {row['explore_fraction']:.0%}")

# comparisons: every method against stability on the same trials (paired differences, paired
# bootstrap 95% intervals). An interval that excludes zero is a difference these trials support.
for c in results["comparisons"]:
    if c["metric"] == "mean_attempts":
        lo, hi = c["ci95"]
        verdict = "fewer attempts" if hi < 0 else "more attempts" if lo > 0 else "no difference shown"
        print(f"{c['method']} - {c['baseline']}, mean attempts: {c['difference']:+.2f} [{lo:+.2f}, {hi:+.2f}] over {c['trials']} "
              f"trials: {verdict}")

# information: did the planner's expected entropy predict the entropy the readings left?
for info in results["information"]:
    if info["attempts"]:
        print(f"{info['method']:12s} expected entropy {info['expected_mean']:.2f}, realised {info['realised_mean']:.2f} nats")
print("plots:", ", ".join(sorted(p.name for p in out.glob("*.png"))))
