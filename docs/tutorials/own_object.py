"""Your own object from a mesh: describe it, simulate its training grasps, fit its models, run
the demo on it.

    python docs/tutorials/own_object.py [--tiny]

The mesh is pybullet_data's duck (a concave OBJ modelled y-up in units of about 5 cm), so the
script runs anywhere probgrasp is installed. On the command line the same is:

    probgrasp train --mesh DUCK.obj --name duck --scale 0.05 --up y --mass 0.2 --friction 0.7 --models-dir my-models
    probgrasp demo --object duck --models-dir my-models

At the defaults (2,400 grasps per grasp type, two types) training simulates for 20-40 minutes
on 2 cores; ``--tiny`` trains on 20 side grasps only, which is enough to run, not to trust.
"""

import sys
from pathlib import Path

import pybullet_data

from probgrasp import Grasp, GraspWorld, Pose2D, load_models
from probgrasp.cli import main as probgrasp

TINY = "--tiny" in sys.argv
duck = Path(pybullet_data.getDataPath()) / "duck.obj"
models_dir = Path("logs/tutorials/my-models")

size = ["--grasps", "20", "--types", "side", "--iterations", "10", "--num-inducing", "8", "--workers", "1"] if TINY else []
status = probgrasp(["train", "--mesh", str(duck), "--name", "duck", "--scale", "0.05", "--up", "y", "--mass", "0.2",
                    "--friction", "0.7", "--models-dir", str(models_dir), "--quiet", *size])
assert status == 0
print("wrote:", ", ".join(sorted(p.name for p in (models_dir / "duck").iterdir())))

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
