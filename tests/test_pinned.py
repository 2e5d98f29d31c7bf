"""The tiny study and the tiny calibration reproduce the numbers pinned in
``tests/fixtures/pinned.json``: every grasp, outcome, belief mean and entropy of the study's
episodes, and every posterior CDF at the truth of the calibration's. A refactor must leave them
as they are; a deliberate change of behaviour (rebuilt models, a new likelihood) regenerates
them, and its commit says why:

    python tests/test_pinned.py --write
"""

import json
import os
import sys
from pathlib import Path

import pytest
from simulators import needs_pybullet

PINNED = Path(__file__).parent / "fixtures" / "pinned.json"


def study_numbers(out: Path) -> list:
    from experiments.sequential_grasping import main

    main(["--preset", "tiny", "--workers", "1", "--quiet", "--out", str(out)])
    episodes = json.loads((out / "episodes.json").read_text())
    return [{"method": e["method"], "true_pose": e["true_pose"],
             "attempts": [{"grasp": a["grasp"], "stable": a["stable"], "mean": a["belief"]["mean"], "entropy": a["belief"]["entropy"],
                           "differential_entropy": a["belief"]["differential_entropy"]} for a in e["attempts"]]}
            for e in episodes]


def calibration_numbers(out: Path) -> list:
    from experiments.calibration import main

    report = main(["--preset", "tiny", "--quiet", "--out", str(out)])
    return [{"true_pose": e["true_pose"], "pit": [a["pit"] for a in e["attempts"]], "grasps": [a["grasp"] for a in e["attempts"]]}
            for e in report["episodes"]]


def numbers(tmp: Path) -> dict:
    return {"study": study_numbers(tmp / "study"), "calibration": calibration_numbers(tmp / "calibration")}


@needs_pybullet  # the pins are PyBullet's grasps
def test_the_tiny_presets_reproduce_their_pinned_numbers(tmp_path):
    if os.environ.get("PROBGRASP_MODELS_DIR"):
        pytest.skip("PROBGRASP_MODELS_DIR is set: the pins are of the shipped models")
    pinned = json.loads(PINNED.read_text())
    assert _close(numbers(tmp_path), pinned)


def _close(got, want, path="") -> bool:
    """``got`` equals ``want`` structurally, floats to 1e-9 relative (the same CPU kind, one thread)."""
    if isinstance(want, dict):
        assert isinstance(got, dict) and sorted(got) == sorted(want), f"{path}: keys {sorted(got)} != {sorted(want)}"
        return all(_close(got[k], want[k], f"{path}.{k}") for k in want)
    if isinstance(want, list):
        assert isinstance(got, list) and len(got) == len(want), f"{path}: {got!r} != {want!r}"
        return all(_close(g, w, f"{path}[{i}]") for i, (g, w) in enumerate(zip(got, want)))
    if isinstance(want, float):
        assert got == pytest.approx(want, rel=1e-9, abs=1e-12), f"{path}: {got!r} != pinned {want!r}"
        return True
    assert got == want, f"{path}: {got!r} != pinned {want!r}"
    return True


if __name__ == "__main__":
    import tempfile

    if sys.argv[1:] != ["--write"]:
        sys.exit(__doc__)
    with tempfile.TemporaryDirectory() as tmp:
        PINNED.write_text(json.dumps(numbers(Path(tmp)), indent=1) + "\n")
    print(f"wrote {PINNED}")
