"""Your own object from a mesh: describe it, build its models with the default recipe, run the
demo on it.

    python docs/tutorials/own_object.py [--tiny]

The mesh is pybullet_data's duck (a concave OBJ modelled y-up in units of about 5 cm), so the
script runs anywhere probgrasp is installed. On the command line the same is:

    probgrasp train --mesh DUCK.obj --name duck --scale 0.05 --up y --mass 0.2 --friction 0.7 --models-dir my-models
    probgrasp demo --object duck --models-dir my-models

``train`` runs the default recipe (``probgrasp.recipe.spec.default_recipe``): simulated grasps
(1,500 per grasp type, two types, in round 1), two rounds of GP fits, simulated episodes for the
likelihood's calibration and a calibration report, 15-25 minutes on 2 cores (a YCB soup can:
16). ``--tiny`` builds on 40 side grasps, 2 episodes per round and 40 particles, which is enough
to run, not to trust.
"""

import sys
from pathlib import Path

import pybullet_data

from probgrasp import Grasp, GraspWorld, Pose2D, load_models
from probgrasp.cli import main as probgrasp

TINY = "--tiny" in sys.argv
duck = Path(pybullet_data.getDataPath()) / "duck.obj"
models_dir = Path("logs/tutorials/my-models")

size = ["--grasps", "40", "--types", "side", "--iterations", "10", "--num-inducing", "6", "--episodes", "2", "--particles", "40",
        "--workers", "1"] if TINY else []
status = probgrasp(["train", "--mesh", str(duck), "--name", "duck", "--scale", "0.05", "--up", "y", "--mass", "0.2",
                    "--friction", "0.7", "--models-dir", str(models_dir), "--quiet", *size])
assert status == 0
written = sorted(p.name for p in (models_dir / "duck").iterdir())
print("wrote:", ", ".join(written))
assert {"object.json", "recipe.toml", "models.pt", "likelihood.json", "calibration_report.md"} <= set(written)
print((models_dir / "duck" / "calibration_report.md").read_text().splitlines()[0])  # the report's title

# The models load like a shipped object's, from the models directory first.
models = load_models("duck", models_dir=models_dir)
print("grasp types:", models.grasp_types)

# The object is simulated like a shipped one once its description is known (load_models or
# probgrasp.sim.get_object with models_dir registers it).
with GraspWorld("duck") as world:
    result = world.execute(Grasp(0.0, 0.0, psi=1.57), Pose2D(0.0, 0.0, 0.0))
    print(f"one grasp: stable={result.stable}, epsilon={result.epsilon:.3f}")

# The demo: one episode with the informative planner, a table per attempt and a recording.
demo = ["--particles", "100", "--attempts", "1"] if TINY else []
assert probgrasp(["demo", "--object", "duck", "--models-dir", str(models_dir), "--out", "logs/tutorials/duck-demo", *demo]) == 0
