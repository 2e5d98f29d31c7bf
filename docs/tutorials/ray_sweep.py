"""Running a sweep on Ray, and checking that the backend does not change the results.

    python docs/tutorials/ray_sweep.py [--tiny] [--address ADDR]

Needs the ``distributed`` extra (``pip install -e '.[distributed]'``: Ray). Every trial carries
its own seeds and runs with one torch thread, so the same study gives the same numbers on the
local process pool and on Ray, whatever the worker count. Without ``--address`` a local Ray is
started for the sweep (about 2.5 s and 700 MB) and stopped after it; with ``--address`` the
trials go to an existing cluster (``ray start --head`` on one machine, ``ray start --address``
on the others).
"""

import json
import sys
from pathlib import Path

from probgrasp.study import main as study

TINY = "--tiny" in sys.argv
address = sys.argv[sys.argv.index("--address") + 1] if "--address" in sys.argv else None
out = Path("logs/tutorials/ray_sweep")
sizes = (["--preset", "tiny"] if TINY else
         ["--objects", "box,mug", "--uncertainty", "large", "--methods", "stability,informative", "--trials", "10", "--attempts", "3"])
common = sizes + ["--seed", "0", "--record-trials", "0", "--quiet"]

study(common + ["--backend", "ray", "--workers", "1" if TINY else "2", "--out", str(out / "ray")] + (["--address", address] if address else []))
study(common + ["--backend", "local", "--workers", "1", "--out", str(out / "local")])

ray_rows, local_rows = (json.loads((out / name / "results.json").read_text())["rows"] for name in ("ray", "local"))
for row in ray_rows:
    print(f"{row['object']} {row['uncertainty']} {row['method']}: success by attempt {row['success_by_attempt']}")
same = [r["success_by_attempt"] for r in ray_rows] == [r["success_by_attempt"] for r in local_rows]
print("Ray and the local pool agree:", same)
assert same
