"""The documentation: every tutorial runs, every page is in the site's navigation, the API
reference covers the front door, and the results pages are what the committed result files give
(regenerated and compared, so a page edited by hand fails here)."""

import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from experiments import results_pages

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
TUTORIALS = sorted((DOCS / "tutorials").glob("*.py"))
FIXTURES = Path(__file__).parent / "fixtures" / "results"  # one small real file per kind, from the experiments' tiny runs
# A tutorial's optional dependency: skipped where it is not installed (the PyBullet world's GraspWorld,
# and the duck of pybullet_data).
NEEDS = {"ray_sweep.py": "ray", "belief_by_hand.py": "pybullet", "own_object.py": "pybullet"}


def test_every_tutorial_is_shown_on_a_page():
    included = {m for page in (DOCS / "tutorials").glob("*.md") for m in re.findall(r'--8<-- "([^"]+)"', page.read_text())}
    assert {f"docs/tutorials/{script.name}" for script in TUTORIALS} == included
    assert len(TUTORIALS) >= 6


@pytest.mark.parametrize("script", TUTORIALS, ids=[s.stem for s in TUTORIALS])
def test_tutorial_runs_at_a_tiny_size(script, tmp_path):
    if script.name in NEEDS and importlib.util.find_spec(NEEDS[script.name]) is None:
        pytest.skip(f"{script.name} needs {NEEDS[script.name]}")
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    done = subprocess.run([sys.executable, str(script), "--tiny"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, f"{script.name} failed:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"


def nav_pages() -> set[str]:
    text = (ROOT / "mkdocs.yml").read_text()
    return set(re.findall(r"([\w./-]+\.md)\s*$", text, flags=re.M))


def test_every_page_is_in_the_navigation():
    pages = {str(p.relative_to(DOCS)) for p in DOCS.rglob("*.md") if "_ext" not in p.parts}
    assert pages == nav_pages()


def test_the_api_reference_covers_every_public_name_of_the_front_door():
    import probgrasp

    front = (DOCS / "api" / "front-door.md").read_text()
    documented = set(re.findall(r"^::: probgrasp\.(\w+)", front, flags=re.M))
    assert set(probgrasp.__all__) <= documented
    for page in (DOCS / "api").glob("*.md"):  # every target exists
        for target in re.findall(r"^::: ([\w.]+)", page.read_text(), flags=re.M):
            module, _, name = target.rpartition(".")
            if name == "GraspWorld" and importlib.util.find_spec("pybullet") is None:
                continue  # the PyBullet world, imported when asked for
            if importlib.util.find_spec(target) is None:
                assert hasattr(importlib.import_module(module), name), f"{page.name}: no {target}"


def test_the_committed_results_pages_are_what_the_result_files_give():
    problems = results_pages.check()
    assert problems == [], "\n".join(problems) + "\nregenerate with `python -m experiments.results_pages`"


def readme_with_block(path: Path) -> Path:
    path.write_text("# x\n\n<!-- results:begin -->\n<!-- results:end -->\n")
    return path


def render_fixtures(tmp_path: Path) -> tuple[Path, Path, Path]:
    results, pages, readme = tmp_path / "results", tmp_path / "pages", readme_with_block(tmp_path / "README.md")
    shutil.copytree(FIXTURES, results)
    results_pages.write(results, pages, readme)
    return results, pages, readme


def load(results: Path, section: str, name: str) -> dict:
    return json.loads((results / section / f"{name}.json").read_text())


def test_the_pages_render_real_result_files(tmp_path):
    results, pages, readme = render_fixtures(tmp_path)
    text = {p.name: p.read_text() for p in pages.glob("*.md")}
    for section in results_pages.SECTIONS.values():
        assert "Not yet run" not in text[section.page]
    for section in ("accuracy", "belief", "calibration", "study", "identity", "benchmarks"):
        for path in (results / section).glob("*.json"):
            provenance = json.loads(path.read_text())["provenance"]
            page = text[results_pages.SECTIONS[section].page]
            assert f"| `results/{section}/{path.name}` | `{provenance['command']}` | {provenance['date']} | {provenance['machine']} |" in page

    a = load(results, "accuracy", "box")
    assert (f"| box | {a['grasps']} | {a['shake_auc']:.3f} | {a['shake_accuracy']:.3f} | {a['shake_brier']:.3f} | {a['joint_coverage95']:.3f} | "
            f"{a['joint_rmse']:.3f} | {a['pad_accuracy']:.3f} | {a['approach_coverage95']:.3f} | {a['nlpd']:.2f} | {a['epsilon_r2']:.2f} |") in text["accuracy.md"]

    b = load(results, "belief", "grid")["rows"][0]
    assert (f"| {b['case']} | {b['attempts']} | {b['num_particles']} | {b['belief']} | {b['mean_error_mm']:.2f} | {b['mean_error_deg']:.2f} | "
            f"{b['tv_distance']:.3f} | {1000 * b['update_s']:.0f} |") in text["belief.md"]

    c = load(results, "calibration", "tiny")
    for r in c["rows"]:
        lo90, hi90 = r["coverage90_ci"]
        lo50, hi50 = r["coverage50_ci"]
        assert (f"| {r['object']} | {r['uncertainty']} | {r['method']} | {r['attempt']} | {r['axis']} | {r['n']} | {r['coverage90']:.3f} | "
                f"[{lo90:.3f}, {hi90:.3f}] | {r['coverage50']:.3f} | [{lo50:.3f}, {hi50:.3f}] |") in text["calibration.md"]
    b90 = c["bands"]["90"]
    assert f"90% intervals, x and y: {b90['in_band']} of {b90['rows']} rows in 85%-95%" in text["calibration.md"]
    recipe = load(results, "calibration", "recipe-box")  # a recipe's own report, beside the experiment's
    assert f"The recipe's report on its report seed {recipe['seed']}" in text["calibration.md"]
    assert f"| box | large | stability | 1 | y | {recipe['rows'][1]['n']} | {recipe['rows'][1]['coverage90']:.3f} |" in text["calibration.md"]

    s = load(results, "study", "tiny")
    for r in s["rows"]:
        assert (f"| {r['object']} | {r['uncertainty']} | {r['method']} | {r['trials']} | "
                + " | ".join(f"{v:.2f}" for v in r["success_by_attempt"]) + f" | {r['mean_attempts']:.2f} | {r['explore_fraction']:.2f} |") in text["study.md"]
    assert s["decisions"]  # the page states the Holm-corrected decisions, each once
    for x in s["decisions"]:
        lo, hi = x["ci_corrected"]
        row = (f"| {x['object']} | {x['uncertainty']} | {x['method']} | {x['difference']:+.2f} | {x['ratio']:.2f} | [{lo:+.2f}, {hi:+.2f}] | "
               f"{x['p_value']:.4f} | {x['p_holm']:.4f} | {x['decision']} |")
        assert text["study.md"].count(row) == 1
    for r in s["rows"]:  # the belief's prediction of its own success, per attempt
        first = r["stability_reliability"][0]
        assert (f"| {r['object']} | {r['uncertainty']} | {r['method']} | {first['expected']:.2f} / {first['at_truth']:.2f} / "
                f"{first['held']:.2f} ({first['attempts']}) |") in text["study.md"]
    for c in s["cells"]:
        lo, hi = c["baseline_first_success_ci"]
        assert f"| {c['object']} | {c['uncertainty']} | {c['baseline_first_success']:.2f} [{lo:.2f}, {hi:.2f}] | {c['baseline_mean_attempts']:.2f} |" in text["study.md"]

    i = load(results, "identity", "tiny")
    for r in i["rows"]:
        lo, hi = r["identified_ci"]
        assert f"| {r['identified_fraction']:.2f} | [{lo:.2f}, {hi:.2f}] |" in text["identity.md"] and f"| {r['object']} | {r['method']} | {r['trials']} |" in text["identity.md"]
    for bin in i["reliability"]:
        assert f"| {bin['bin'][0]:g}-{bin['bin'][1]:g} | {bin['attempts']} | {bin['stated']:.3f} | {bin['actual']:.3f} |" in text["identity.md"]

    sim = load(results, "benchmarks", "sim")["runs"][0]
    assert f"| {sim['workers']} | {sim['attempts_per_s']:.1f} | {sim['speedup']:.2f} |" in text["benchmarks.md"]
    plan = load(results, "benchmarks", "planning")
    assert f"| {1000 * plan['stability_s']:.0f} ms | {plan['informative_s']:.2f} s | {plan['lookahead_s']:.2f} s |" in text["benchmarks.md"]
    belief = load(results, "benchmarks", "belief")
    assert (f"| box | {1000 * belief['current']['box']['median_s']:.0f} ms | {1000 * belief['baseline']['box']['median_s']:.0f} ms | "
            f"{belief['ratio']['box']:.2f} |") in text["benchmarks.md"]

    # Every figure a page shows was drawn, as a PNG.
    for page in text.values():
        for name in re.findall(r"\]\(figures/([^)]+)\)", page):
            assert (pages / "figures" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(list((pages / "figures").glob("*.png"))) >= 10

    # The README's headline table: a line per claim, from the files, none "not yet".
    block = readme.read_text()
    assert "no result committed yet" not in block and "](docs/results/calibration.md)" in block
    claim = s["cells"][0]["paper_claim"]  # the paper's claim per regime, as the decisions decide it
    assert f"{a['shake_auc']:.3f}" in block and f"{claim['decision']} ({claim['difference']:+.2f}, Holm p {claim['p_holm']:.3f})" in block
    assert results_pages.check(results, pages, readme) == []


def test_the_calibration_page_splits_coverage_by_approach_when_a_run_has_both(tmp_path):
    results, pages, readme = render_fixtures(tmp_path)
    assert "split by the approach" not in (pages / "calibration.md").read_text()  # the fixtures have none
    data = load(results, "calibration", "tiny")
    data["by_approach"] = [{"object": "box", "uncertainty": "large", "method": "informative", "attempt": 1, "approach": approach, "axis": "x",
                            "n": 40, "coverage90": c90, "coverage90_ci": [c90 - 0.1, c90 + 0.05], "coverage50": c50}
                           for approach, c90, c50 in (("side", 0.9, 0.5), ("top", 0.625, 0.3))]
    (results / "calibration" / "tiny.json").write_text(json.dumps(data))
    results_pages.write(results, pages, readme)
    page = (pages / "calibration.md").read_text()
    assert "| box | large | informative | 1 | top | x | 40 | 0.625 | [0.525, 0.675] | 0.300 |" in page
    assert "| box | large | informative | 1 | side | x | 40 | 0.900 | [0.800, 0.950] | 0.500 |" in page


def test_without_result_files_every_page_says_not_yet_run(tmp_path):
    results, pages, readme = tmp_path / "results", tmp_path / "pages", readme_with_block(tmp_path / "README.md")
    results.mkdir()
    results_pages.write(results, pages, readme)
    for section in results_pages.SECTIONS.values():
        page = (pages / section.page).read_text()
        assert "Not yet run" in page and "python -m experiments.results_pages add" in page
    claims = [line for line in readme.read_text().splitlines() if line.startswith("| ") and "claim" not in line and "---" not in line]
    assert len(claims) >= 6 and all("no result committed yet" in line for line in claims)
    assert not (pages / "figures").exists() or not list((pages / "figures").glob("*.png"))


def test_check_fails_when_a_page_and_its_files_disagree(tmp_path):
    results, pages, readme = render_fixtures(tmp_path)
    assert results_pages.check(results, pages, readme) == []
    page = pages / "calibration.md"
    original = page.read_text()
    first = load(results, "calibration", "tiny")["rows"][0]
    edited = original.replace(f"| {first['coverage90']:.3f} |", f"| {abs(first['coverage90'] - 0.1):.3f} |", 1)
    assert edited != original
    page.write_text(edited)  # a number edited by hand
    assert any("calibration.md" in p for p in results_pages.check(results, pages, readme))
    page.write_text(original)
    data = load(results, "study", "tiny")  # a result file changed without regenerating
    for x in data["decisions"] + [c["paper_claim"] for c in data["cells"]]:
        x["difference"] += 0.5  # the paper's claim the README's headline quotes, too
    (results / "study" / "tiny.json").write_text(json.dumps(data))
    problems = results_pages.check(results, pages, readme)
    assert any("study.md" in p for p in problems) and any("README" in p for p in problems)
    results_pages.write(results, pages, readme)
    assert results_pages.check(results, pages, readme) == []
    (pages / "figures" / "study-tiny-success.png").unlink()  # a figure gone
    assert any("study-tiny-success.png" in p for p in results_pages.check(results, pages, readme))
    (pages / "notes.md").write_text("hand-written")  # a page no file gives
    assert any("notes.md" in p for p in results_pages.check(results, pages, readme))


SLOW = [0.2, 0.3, 0.4, 0.5, 0.6]  # stability's success by attempt: 4.0 attempts, 2.5 of them by attempt 3
LATE_ROOM = [0.2, 0.3, 1.0]  # 2.5 attempts, every one of them by attempt 3


def study_cell(success, room=None, ratio=1.0, ci=(-0.3, 0.3)):
    """A study cell as ``probgrasp.study_stats.cells`` writes it, with stability's row (its cumulative
    ``success`` by attempt) and its best planner at ``ratio``."""
    from probgrasp.study_stats import told_from

    baseline = told_from(success, len(success) + 1)
    cell = {"object": "box", "uncertainty": "large", "trials": 100, "baseline_mean_attempts": baseline,
            "best": {"method": "informative", "ratio": ratio, "ci_corrected": list(ci), "meets_target": ratio <= 0.85 and ci[1] < 0}}
    if room is not None:
        cell.update(room=room, room_ci95=[room - 0.1, room + 0.1], has_room=room >= 0.2, attainable_ratio=(baseline - room) / baseline)
    return cell, [{"object": "box", "uncertainty": "large", "method": "stability", "success_by_attempt": success}]


@pytest.mark.parametrize("cell, kind, said", [
    (study_cell(SLOW), "no oracle", "-"),
    (study_cell(SLOW, room=1.5, ratio=0.8, ci=(-1.2, -0.1)), "met", "`informative` needs 0.80"),
    (study_cell(SLOW, room=0.1), "no room", "0.10 [0.00, 0.20]"),
    (study_cell(SLOW, room=0.4), "bounded", "needs 0.900 of stability's"),  # (4.0 - 0.4) / 4.0
    (study_cell(SLOW, room=0.7, ci=(-0.9, 0.9)), "noise", "a win needs 0.90 attempts"),  # the half-width, more than the room
    (study_cell(SLOW, room=1.5, ci=(-0.35, 0.35)), "untaken", "a win needs 0.60 attempts, 40% of the room"),  # 0.15 of 4.0
    (study_cell(LATE_ROOM, room=1.0, ci=(-0.35, 0.35)), "second attempt", "stability would need 1.000 of its attempts"),
])
def test_the_study_page_says_per_cell_why_no_planner_wins(cell, kind, said):
    from experiments._study_page import verdict

    got, text = verdict(*cell)
    assert got == kind and said in text


def test_add_commits_the_summary_with_its_provenance(tmp_path):
    run = tmp_path / "logs" / "calibration"
    run.mkdir(parents=True)
    report = {"config": {"seed": 3}, "rows": [{"object": "box", "axis": "x", "pit": [0.1, 0.5], "coverage90": 1.0}], "bands": {},
              "episodes": [{"object": "box", "attempts": []}]}
    (run / "calibration.json").write_text(json.dumps(report))
    out = results_pages.add("calibration", run, "python -m experiments.calibration --seed 3 --out logs/calibration", name="seed3",
                            machine="a test machine", results=tmp_path / "results")
    assert out == tmp_path / "results" / "calibration" / "seed3.json"
    saved = json.loads(out.read_text())
    assert "episodes" not in saved and "pit" not in saved["rows"][0] and saved["rows"][0]["coverage90"] == 1.0
    p = saved["provenance"]
    assert p["kind"] == "calibration" and p["command"].startswith("python -m experiments.calibration") and p["machine"] == "a test machine"
    assert re.fullmatch(r"\d{4}-\d{2}-\d{2}", p["date"]) and "torch" in p["versions"]
    for bad in ({"kind": "nonsense"}, {"name": "Bad Name"}, {"command": "  "}, {"date": "yesterday"}):
        args = {"kind": "calibration", "path": run, "command": "x", "name": "ok", "results": tmp_path / "results", **bad}
        with pytest.raises(ValueError):
            results_pages.add(args.pop("kind"), args.pop("path"), args.pop("command"), **args)
    with pytest.raises(ValueError, match="no accuracy.json"):
        results_pages.add("model_accuracy", run, "x", results=tmp_path / "results")
    # The object names an accuracy file; a file without provenance is refused when rendering.
    (tmp_path / "acc").mkdir()
    (tmp_path / "acc" / "accuracy.json").write_text(json.dumps({"object": "mug", "grasps": 6}))
    assert results_pages.add("model_accuracy", tmp_path / "acc", "x", results=tmp_path / "results").name == "mug.json"
    (tmp_path / "results" / "study").mkdir()
    (tmp_path / "results" / "study" / "typed.json").write_text(json.dumps({"rows": []}))
    with pytest.raises(ValueError, match="no provenance"):
        results_pages.render(tmp_path / "results")


def test_logs_hold_only_what_runs_write():
    """Results live in results/; logs/ is what runs write locally, and git holds only its README."""
    listed = subprocess.run(["git", "ls-files", "logs"], cwd=ROOT, capture_output=True, text=True)
    if listed.returncode != 0:
        pytest.skip("not a git checkout")
    assert listed.stdout.split() in ([], ["logs/README.md"])


@pytest.mark.skipif(importlib.util.find_spec("mkdocs") is None, reason="the docs extra is not installed (make docs installs it)")
def test_the_site_builds_strictly(tmp_path):
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    done = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
