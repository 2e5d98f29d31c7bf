"""Long runs survive: a study killed half way resumes from its journal to the results an
uninterrupted run gives, leaving no worker process and no partial recording behind; a second run
on the same output directory is refused."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from probgrasp.io import output_lock
from probgrasp.study import main as study_main

ROOT = Path(__file__).resolve().parents[1]
STUDY = ["--objects", "box", "--uncertainty", "large", "--methods", "stability,informative", "--trials", "3", "--attempts", "2",
         "--particles", "150", "--grasps", "40", "--samples", "4", "--record-trials", "1", "--bootstrap", "200", "--seed", "5"]


def children(pid: int) -> list[int]:
    """The live processes whose parent is ``pid`` (from /proc)."""
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid and fields[0] != "Z":
                out.append(int(entry.name))
    return out


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def comparable(out: Path) -> dict:
    report = json.loads((out / "results.json").read_text())
    return {"rows": report["rows"], "comparisons": report["comparisons"]}


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_killed_study_resumes_to_the_uninterrupted_results(tmp_path):
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    study_main(STUDY + ["--workers", "2", "--quiet", "--out", str(whole)])
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    run = subprocess.Popen([sys.executable, "-m", "experiments.sequential_grasping", *STUDY, "--workers", "2", "--quiet", "--out", str(killed)],
                           cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    journal = killed / "journal.jsonl"
    deadline = time.time() + 240
    while time.time() < deadline and not (journal.is_file() and journal.read_text().count("\n") >= 1):
        time.sleep(0.05)
    workers = children(run.pid)
    run.send_signal(signal.SIGKILL)
    run.wait()
    finished = journal.read_text().count("\n")
    assert 1 <= finished < 6, "the study was not killed half way"
    deadline = time.time() + 2  # at once: not after finishing the episodes they were running
    while time.time() < deadline and any(alive(w) for w in workers):
        time.sleep(0.05)
    assert workers and not any(alive(w) for w in workers), "the killed study's workers kept running"
    with pytest.raises(SystemExit):  # an unfinished run's directory is not silently reused
        study_main(STUDY + ["--workers", "1", "--quiet", "--out", str(killed)])
    study_main(STUDY + ["--workers", "2", "--quiet", "--resume", "--out", str(killed)])
    assert comparable(killed) == comparable(whole)
    assert not journal.exists() and not list(killed.rglob("*.partial"))
    assert sorted(p.name for p in (killed / "recordings").glob("*.rrd")) == sorted(p.name for p in (whole / "recordings").glob("*.rrd"))


def test_a_second_run_on_a_locked_output_directory_is_refused(tmp_path):
    with output_lock(tmp_path / "out"):
        with pytest.raises(RuntimeError, match="being written by another run"):
            study_main(["--preset", "tiny", "--workers", "1", "--quiet", "--out", str(tmp_path / "out")])
    assert not (tmp_path / "out" / "results.json").exists()
