"""The README: short, its Python examples run as written (importing from the front door alone),
its set-up keeps torch first, and its links lead somewhere."""

import re
from pathlib import Path

import pytest
from simulators import HAS_PYBULLET, PYBULLET_REASON

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
TEXT = README.read_text()
BLOCKS = re.findall(r"```python\n(.*?)```", TEXT, flags=re.S)


def test_readme_is_short():
    assert len(TEXT.splitlines()) <= 250


def test_readme_has_examples():
    assert len(BLOCKS) >= 4


def test_setup_installs_torch_first():
    assert "pip install torch==2.13.0" in TEXT
    assert TEXT.index("torch==2.13.0") < TEXT.index("pip install -e")


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_readme_examples_import_from_the_front_door(index):
    for line in BLOCKS[index].splitlines():
        if re.match(r"\s*(from|import)\s+probgrasp", line):
            assert re.match(r"\s*from probgrasp import ", line), f"README example {index + 1} reaches past the front door: {line}"


def test_readme_links_lead_somewhere():
    for target in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", TEXT):
        if not re.match(r"[a-z]+://", target):
            assert (ROOT / target).exists(), f"README links to {target}, which does not exist"


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_readme_example_runs(index, tmp_path, monkeypatch):
    if "GraspWorld" in BLOCKS[index] and not HAS_PYBULLET:
        pytest.skip(PYBULLET_REASON)
    monkeypatch.chdir(tmp_path)
    namespace = {}
    exec(compile(BLOCKS[index], f"README.md example {index + 1}", "exec"), namespace)
    if "def my_prior" in BLOCKS[index]:
        from probgrasp.model import check_prior

        assert check_prior(namespace["my_prior"]) == ("x", "y", "theta")
