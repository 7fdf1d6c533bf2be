# Two commands for a fresh machine (see README.md):  make reproduce   and   make test
# Both build .venv on first use. PROFILE=ci|quick|full picks the budget of `make reproduce`.

PYTHON  ?= $(shell command -v python3.11 || command -v python3)
VENV    := .venv
PY      := $(VENV)/bin/python
PROFILE ?= full
# Extra pip arguments for the torch install, e.g. on a laptop without a local wheel:
#   make test TORCH_PIP_ARGS="--index-url https://download.pytorch.org/whl/cpu"
TORCH_PIP_ARGS ?=
# A hung notebook cell fails after this many seconds instead of passing silently.
CELL_TIMEOUT ?= 300
STAMP   := $(VENV)/.installed

.PHONY: test unit nbval reproduce lab lint clean-venv

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	# torch first and pinned: 2.13.0 resolves to the CPU wheel on this machine's disk, and a
	# project dependency that 2.13.0 already satisfies installs nothing more.
	$(PY) -m pip install --quiet torch==2.13.0 $(TORCH_PIP_ARGS)
	$(PY) -m pip install --quiet -e ".[dev]"
	# optional independent implementations for cross-check tests; absent means those tests skip
	$(PY) -m pip install --quiet -e ".[dev,reference]" || echo "reference extra unavailable: the rsplan cross-check skips (and fails under CI=true)"
	touch $(STAMP)

test: lint unit nbval

unit: $(STAMP)
	$(PY) -m pytest tests -q

# Story notebooks under the ci profile; the exercise notebooks (notebooks/exercises/) in the same run with
# their blanks filled from drip_lite/exercises/solutions.py (DRIP_SOLUTIONS=1), so their checkers must pass.
nbval: $(STAMP)
	DRIP_PROFILE=ci DRIP_SOLUTIONS=1 MPLBACKEND=Agg $(PY) -m pytest -q -p no:cacheprovider \
		--nbval-lax --nbval-current-env --nbval-cell-timeout=$(CELL_TIMEOUT) notebooks

reproduce: $(STAMP)
	$(PY) -m drip_lite reproduce --profile $(PROFILE)

# as root (a container, a CI box) JupyterLab refuses to start without --allow-root
lab: $(STAMP)
	$(VENV)/bin/jupyter lab notebooks $(if $(filter 0,$(shell id -u)),--allow-root,)

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	# the layers of ARCHITECTURE.md: no upward import, no cycle, no torch in the world ([tool.importlinter])
	$(VENV)/bin/lint-imports --no-cache --no-logo

clean-venv:
	rm -rf $(VENV)
