"""The recipe: its file, a tiny build end to end (twice: bit-identical), and the fits on episodes
against synthetic episodes drawn from a known likelihood."""

import hashlib
import json
import warnings

import pytest
import torch

from probgrasp.likelihood import Calibration, GraspLikelihood, TypeCalibration
from probgrasp.pose import Grasp, GraspSet
from probgrasp.recipe.shared_error import Episode, fit_rate, fit_shared_error
from probgrasp.recipe.spec import RecipeError, default_recipe, parse
from probgrasp.sim.installed import DEFAULT_WORLD

from simulators import needs_mujoco, needs_pybullet
from test_likelihood import FakeModels

TINY = """
object = "box"

[models]
types = ["side"]
num_inducing = 6
iterations = 10

[data]
grasps = 40

[episodes]
particles = 40
candidates = 8
readings = 2
attempts = 2

[planned]
planners = ["stability"]
uncertainty = ["large"]
episodes = 2
seed = 11

[fit]
planners = ["stability", "informative"]
uncertainty = ["large"]
episodes = 2
seed = 12

[report]
planners = ["stability"]
uncertainty = ["large"]
episodes = 3
seed = 13
"""


MUJOCO = 'world = "mujoco"\n' + TINY



def test_a_recipe_file_is_parsed_and_checked():
    recipe = parse(TINY)
    assert recipe.object == "box" and recipe.models.types == ("side",) and recipe.fit.planners == ("stability", "informative")
    assert recipe.sha256 == hashlib.sha256(TINY.encode()).hexdigest()
    assert parse(recipe.to_toml()).to_dict() == recipe.to_dict()
    for bad, message in ((TINY.replace("[data]", "[data]\nsize = 3"), "unknown key"), (TINY.replace('types = ["side"]', 'types = ["hand"]'), "unknown"),
                         (TINY.replace("seed = 12", "seed = 11"), "seeds of their own"), (TINY.replace('"informative"]', '"psychic"]'), "psychic"),
                         (TINY.replace("grasps = 40", "grasps = 0"), "positive"), ("object = 3", "object"), ("[[", "TOML"),
                         (MUJOCO.replace('"mujoco"', '"gazebo"'), "world must be one of pybullet, mujoco"),
                         (MUJOCO.replace('"mujoco"', '"replay:a.jsonl"'), "world must be one of pybullet, mujoco")):
        with pytest.raises(RecipeError, match=message):
            parse(bad)
    user = default_recipe("duck")
    assert user.object == "duck" and len({user.planned.seed, user.fit.seed, user.report.seed}) == 3
    assert recipe.world == "pybullet" and user.world == DEFAULT_WORLD and parse(MUJOCO).world == "mujoco"  # a file that names none: PyBullet
    assert default_recipe("duck", world="mujoco").world == "mujoco" and 'world = "mujoco"' in default_recipe("duck", world="mujoco").text


@needs_pybullet  # a PyBullet recipe
@pytest.mark.slow
def test_a_tiny_recipe_builds_its_models_and_rebuilds_them_bit_identically(tmp_path):
    from probgrasp.gp.checkpoint import load_models
    from probgrasp.likelihood import likelihood_for
    from probgrasp.recipe.build import build

    recipe = parse(TINY)
    files = ("models.pt", "data_side.npz", "planned_side.npz", "likelihood.json")
    digests = []
    for name, workers in (("a", 1), ("b", 2)):
        path = build(recipe, tmp_path / name, workers=workers, progress=False)
        digests.append({f: hashlib.sha256((path.parent / f).read_bytes()).hexdigest() for f in files})
    assert digests[0] == digests[1]  # the same recipe, any worker count: the same files
    out = tmp_path / "a" / "box"
    sidecar = json.loads((out / "models.json").read_text())
    assert sidecar["recipe"]["sha256"] == recipe.sha256 and sidecar["stage"] == "round 2"
    assert sidecar["data"]["side"]["size"] == 40 + 4  # round 1 and the planned episodes' attempts
    likelihood = likelihood_for(load_models(out / "models.pt"))
    assert likelihood.calibration.checkpoint_sha256 == sidecar["checkpoint_sha256"] and likelihood.calibration.recipe_sha256 == recipe.sha256
    report = json.loads((out / "calibration_report.json").read_text())
    assert report["seed"] == 13 and report["episodes"] == 3 and {r["axis"] for r in report["rows"]} == {"x", "y", "theta"}
    assert set(report["bands"]) == {"90", "50"} and (out / "calibration_report.md").is_file()
    assert (out / "recipe.toml").read_text() == TINY


@pytest.mark.slow
@needs_mujoco
@needs_pybullet  # compared with PyBullet's grasps
def test_a_tiny_recipe_on_mujoco_builds_its_models_from_mujoco_grasps(tmp_path):
    """``world = "mujoco"``: round 1's grasps and every round's episodes are made in MuJoCo, the
    sidecar and the report say so, and an episode in PyBullet on these models is warned about."""
    import numpy as np

    from probgrasp.episode import ModelsWorldWarning, run_episode
    from probgrasp.gp.checkpoint import load_models
    from probgrasp.gp.dataset import GraspDataset
    from probgrasp.priors import large_uncertainty
    from probgrasp.recipe.build import build, round_trials, simulate_dataset, stored_world

    recipe = parse(MUJOCO)
    path = build(recipe, tmp_path, workers=1, progress=False)
    out = path.parent
    sidecar = json.loads((out / "models.json").read_text())
    assert sidecar["world"] == sidecar["recipe"]["world"] == "mujoco" and sidecar["recipe"]["sha256"] == recipe.sha256
    assert json.loads((out / "calibration_report.json").read_text())["world"] == "mujoco" and stored_world(out) == "mujoco"
    data = GraspDataset.load(out / "data_side.npz")
    assert len(data) == 40
    # The same 40 relative poses in each world (the recipe's data seed): MuJoCo's readings, not PyBullet's.
    mujoco = simulate_dataset("box", "side", 40, recipe.data.seed, workers=1, progress=False, world="mujoco")
    pybullet = simulate_dataset("box", "side", 40, recipe.data.seed, workers=1, progress=False, world="pybullet")
    assert np.array_equal(data.relative, pybullet.relative) and np.array_equal(data.joint_angles, mujoco.joint_angles)
    assert not np.allclose(data.joint_angles, pybullet.joint_angles, atol=1e-3)
    assert {t.world for spec in (recipe.planned, recipe.fit, recipe.report) for t in round_trials(recipe, spec, "x", tmp_path)} == {"mujoco"}
    models = load_models(path)
    assert models.world == "mujoco" and load_models("box").world == "pybullet"  # the shipped models: their recipe's world
    episode = dict(true_pose=(0.01, 0.0, 0.3), attempts=1, seed=0, num_particles=40, planner_options={"num_grasps": 8}, models=models)
    with pytest.warns(ModelsWorldWarning, match="the grasps are made in pybullet, the models were learned elsewhere .the box's in mujoco"):
        run_episode(large_uncertainty(), "box", "stability", **episode)
    with warnings.catch_warnings():
        warnings.simplefilter("error", ModelsWorldWarning)
        run_episode(large_uncertainty(), "box", "stability", world="mujoco", **episode)


def synthetic_episodes(calibration: Calibration, count: int, seed: int) -> list[Episode]:
    """Episodes whose readings the fake models' likelihood with ``calibration`` draws at the true
    pose, attempt by attempt, each given those before it: three side grasps a few mm apart."""
    lik = GraspLikelihood(FakeModels(), calibration)
    g = torch.Generator().manual_seed(seed)
    out = []
    for k in range(count):
        truth = (torch.rand(3, generator=g, dtype=torch.float64) - 0.5) * torch.tensor([0.02, 0.02, 0.4], dtype=torch.float64)
        attempts = []
        for t in range(3):
            shift = torch.randn(3, generator=g, dtype=torch.float64) * torch.tensor([0.003, 0.003, 0.05], dtype=torch.float64)
            grasp = Grasp(float(truth[0] + shift[0]), float(truth[1] + shift[1]), float(truth[2] + shift[2]))
            (_, part), = lik.next_attempt(attempts, GraspSet.from_grasps([grasp]), truth[None]).parts
            readings = part.sample(torch.zeros(1, dtype=torch.long), seed=1000 * seed + 10 * k + t).map(lambda v: v[0, 0])
            attempts.append((grasp, readings))
        out.append(Episode(truth, attempts))
    return out


def test_the_shared_error_fit_finds_the_share_the_episodes_were_drawn_with():
    truth = Calibration({"side": TypeCalibration(share=0.8, lengthscale=(0.008, 0.008, 0.1)), "top": TypeCalibration()})
    episodes = synthetic_episodes(truth, 60, seed=1)
    fit = fit_shared_error(FakeModels(), "side", episodes)
    assert fit["episodes"] == 60 and fit["log_score"] > fit["log_score_independent"] + 10
    assert 0.6 <= fit["share"] <= 0.9
    independent = fit_shared_error(FakeModels(), "side", synthetic_episodes(Calibration.default(("side", "top")), 60, seed=2))
    assert independent["share"] == 0.0  # whatever share fits the noise best does not pay for its parameters


def test_the_rate_is_one_for_a_correct_model_and_below_one_for_an_overconfident_one():
    truth = Calibration({"side": TypeCalibration(share=0.8, lengthscale=(0.008, 0.008, 0.1)), "top": TypeCalibration()})
    episodes = synthetic_episodes(truth, 80, seed=3)
    correct = fit_rate(GraspLikelihood(FakeModels(), truth), "side", episodes)
    assert correct["rate"] == 1.0 and correct["interval"][0] < 1.0 < correct["interval"][1]
    # The same episodes read as if every attempt were independent: each repeats its neighbours'
    # errors, so the likelihood claims more than the episodes hold.
    naive = fit_rate(GraspLikelihood(FakeModels()), "side", episodes)
    assert naive["sandwich"] < correct["sandwich"] and naive["interval"][0] < 1.0


@needs_pybullet  # a PyBullet recipe
@pytest.mark.parametrize("stored, reused", [("pybullet", True), ("mujoco", False)])
def test_grasps_stored_by_a_build_in_another_world_are_not_reused(tmp_path, monkeypatch, stored, reused):
    import numpy as np

    import probgrasp.recipe.build as build_module
    from probgrasp.gp.dataset import GraspDataset, sample_relative_poses

    class Stop(Exception):
        pass

    out = tmp_path / "box"
    out.mkdir()
    (out / "recipe.toml").write_text(f'world = "{stored}"\n' + TINY)  # the last build's recipe
    n = 40
    relative = sample_relative_poses(n, np.random.default_rng(0))  # round 1's poses of TINY's data seed
    GraspDataset(relative=relative, joint_angles=np.zeros((n, 6)), pads=np.zeros((n, 7)), stable=np.zeros(n), epsilon=np.zeros(n),
                 approach_shortfall=np.zeros(n), approach_stop=np.zeros(n, dtype=np.int64), displacement=np.zeros((n, 3))).save(out / "data_side.npz")
    simulated = []

    def simulate(*args):
        simulated.append(args)
        raise Stop

    monkeypatch.setattr(build_module, "simulate_dataset", simulate)
    monkeypatch.setattr(build_module.Builder, "_fit", lambda self, *a: (_ for _ in ()).throw(Stop()))
    with pytest.raises(Stop):
        build_module.build(parse(TINY), tmp_path, workers=1, progress=False)  # a PyBullet recipe
    assert (not simulated) == reused
