"""The package's layers (``[tool.importlinter]`` in pyproject.toml): a module imports only from
the layers below it, so inference never reaches up into the planners or the command line."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_layers_hold():
    lint = shutil.which("lint-imports", path=str(Path(sys.executable).parent))
    if lint is None:
        pytest.fail("lint-imports is missing: install the dev extra (pip install -e '.[dev]')")
    done = subprocess.run([lint, "--no-cache"], cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-2000:]


def test_no_import_cycles():
    """No module reaches itself through its imports (lazy imports inside functions included)."""
    grimp = pytest.importorskip("grimp")  # import-linter's graph builder, installed with it
    graph = grimp.build_graph("probgrasp", cache_dir=None)
    cycles = sorted((m, n) for m in graph.modules for n in graph.find_modules_directly_imported_by(m)
                    if graph.chain_exists(importer=n, imported=m))
    assert not cycles, f"modules importing each other (directly or through others): {cycles}"


MAX_LINES = 600  # a module past this holds more than one job: split it


def test_no_module_is_too_long():
    long = {str(p.relative_to(ROOT)): n for p in sorted((ROOT / "probgrasp").rglob("*.py")) + sorted((ROOT / "experiments").glob("*.py"))
            if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert not long, f"modules over {MAX_LINES} lines: {long}"
