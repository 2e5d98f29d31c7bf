# Entry points for a fresh clone: `make demo`, `make test` and `make docs`. Each creates .venv when missing.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

PYTEST_ARGS ?=

.PHONY: setup demo test docs wheel clean

$(STAMP): pyproject.toml Makefile
	test -d $(VENV) || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	# torch first, pinned, so that nothing later pulls a CUDA build.
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[dev,distributed,mujoco]'
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(BIN)/probgrasp demo

test: $(STAMP)
	$(BIN)/python -m pytest $(PYTEST_ARGS)

DOCS_STAMP := $(VENV)/.docs-installed

$(DOCS_STAMP): $(STAMP)
	$(BIN)/pip install --quiet -e '.[dev,distributed,mujoco,docs]'
	touch $(DOCS_STAMP)

# The site in site/: the results pages must be what results/ gives, then a strict build
# (a broken link, a page missing from the nav or a bad API reference fails it).
docs: $(DOCS_STAMP)
	$(BIN)/python -m experiments.results_pages --check
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict

# A wheel with the shipped assets in dist/ (install it anywhere after torch==2.13.0).
wheel: $(STAMP)
	$(BIN)/pip wheel --quiet --no-deps --no-build-isolation -w dist .

clean:
	rm -rf $(VENV) build dist site *.egg-info
