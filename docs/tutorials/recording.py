"""Viewing and querying a rerun recording of an episode.

    python docs/tutorials/recording.py [--tiny]

``run_episode(..., recording=PATH)`` writes the belief's evolution to an ``.rrd`` file (rerun-sdk
0.41). Open it in the viewer with ``probgrasp view PATH`` (``--web`` for the web viewer, no
display needed). This script reads it back without a viewer: first with rerun's own chunk
reader, then with ``probgrasp.record.read_recording``, which flattens it into Python lists.
"""

import sys
from pathlib import Path

import numpy as np
import rerun as rr

from probgrasp import priors, run_episode
from probgrasp.record import read_recording

TINY = "--tiny" in sys.argv
out = Path("logs/tutorials/recording")
out.mkdir(parents=True, exist_ok=True)
path = out / "episode.rrd"

episode = run_episode(priors.large_uncertainty(), object="box", method="stability", attempts=1 if TINY else 3, seed=0,
                      num_particles=100 if TINY else 500, planner_options={"num_grasps": 20 if TINY else 100, "num_samples": 2 if TINY else 8},
                      recording=path)
print(f"episode: success {episode.success} after {episode.attempts_used} attempt(s); wrote {path} ({path.stat().st_size // 1024} kB)")

# 1. rerun's reader: a recording is a stream of chunks, each for one entity path, with an Arrow
#    record batch whose columns are the timelines (attempt, sim_time, log_time) and components
#    (``Archetype:field``, or a bare name for the per-point AnyValues such as ``weight``).
entities = set()
weights_by_attempt = {}
for chunk in rr.chunk.RrdReader(str(path)).stream():
    entities.add(chunk.entity_path)
    if chunk.entity_path == "/world/belief/particles":
        batch = chunk.to_record_batch()  # log_time is in nanoseconds: read the columns you need by name
        attempts, weights_column = batch.column("attempt").to_pylist(), batch.column("weight").to_pylist()
        for attempt, weights in zip(attempts, weights_column):
            weights_by_attempt[attempt] = np.asarray(weights)
print("entities:", ", ".join(sorted(e for e in entities if not e.startswith("/world/sim"))))
for attempt, w in sorted(weights_by_attempt.items()):
    print(f"  attempt {attempt}: {len(w)} particles, largest weight {w.max():.3f}, ESS {1 / np.sum(w ** 2):.1f}")

# 2. probgrasp's reader: {entity: {column: [value per row]}, "timelines": {...}}.
data = read_recording(path)
entropy = data["plots/entropy"]
print("timelines:", {name: values[:4] for name, values in data["timelines"].items() if name != "log_time"})
# The paper's discrete entropy of the weights returns to log N after each resampling (equal
# weights again); the particles' spread is in their positions, hence the k-NN entropy beside it.
print("entropy by attempt:", [(a, round(v[0], 2)) for a, v in zip(entropy["attempt"], entropy["Scalars:scalars"])])
contacts = data.get("world/hand/contacts")
if contacts:
    print("contact links of the first attempt:", contacts["link"][0])
print(f"open it with: probgrasp view {path}")
