import json

from probgrasp.cli import main as cli_main
from probgrasp.pose import Grasp
from probgrasp.runner import simulate_grasps


def test_workers_give_the_same_results_in_order():
    jobs = [(Grasp(0.0, 0.0, 0.0), (0.0, dy, 0.0)) for dy in (0.0, 0.01, 0.15)]
    serial = simulate_grasps("box", jobs, workers=1, progress=False)
    parallel = simulate_grasps("box", jobs, workers=2, progress=False)
    assert [r.to_dict() for r in serial] == [r.to_dict() for r in parallel]
    assert [r.object_pose[1] for r in parallel] == [0.0, 0.01, 0.15]


def test_benchmark_tiny_preset(tmp_path):
    from experiments.benchmark_sim import main

    report = main(["--attempts", "4", "--workers", "1", "--out", str(tmp_path)])
    saved = json.loads((tmp_path / "benchmark_sim.json").read_text())
    assert saved["runs"][0]["attempts_per_s"] > 0 and saved == json.loads(json.dumps(report))


def test_cli_grasp_prints_readings_and_writes_json(tmp_path, capsys):
    assert cli_main(["grasp", "--object", "box", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "joint angles" in out and "stable (shake test): True" in out
    assert json.loads((tmp_path / "grasp.json").read_text())["stable"] is True
