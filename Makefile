# make demo:      set up .venv (if missing) and run the demo on the built-in synthetic clip -> outputs/demo
# make test:      set up .venv (if missing) and run the whole test suite (what CI runs: .ci/run)
# make test-fast: the quick tier for the edit-test loop (no tests marked slow, one process per core)
# make lint:      ruff's linter and formatter check
# The versions installed are those of .ci/constraints.txt (the suite was last green on them); make CONSTRAINTS=
# installs the newest releases pyproject.toml allows instead, and make constraints records the installed ones.
PYTHON      ?= python3
VENV        ?= .venv
PY          := $(VENV)/bin/python
PIP         := $(PY) -m pip
TORCH       ?= torch==2.13.0
CONSTRAINTS ?= .ci/constraints.txt
PIP_C       := $(if $(CONSTRAINTS),-c $(CONSTRAINTS),)
STAMP       := $(VENV)/.installed

.PHONY: setup demo test test-fast lint constraints clean

$(PY):
	$(PYTHON) -m venv $(VENV)

# torch first (the CPU wheel, only when no torch is importable in the venv), then the package and its test extra.
$(STAMP): $(PY) pyproject.toml $(CONSTRAINTS)
	@$(PY) -c "import torch" 2>/dev/null || $(PIP) install -q $(PIP_C) "$(TORCH)"
	$(PIP) install -q $(PIP_C) -e '.[test]'
	@touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/torchpose demo output_dir=outputs/demo

test: $(STAMP)
	$(PY) -m pytest -q

# one process per core (pytest-xdist), one torch thread each
test-fast: $(STAMP)
	OMP_NUM_THREADS=1 $(PY) -m pytest -q -m "not slow" -n auto

lint: $(STAMP)
	$(PY) -m ruff check torchpose tests experiments
	$(PY) -m ruff format --check torchpose tests experiments

constraints: $(STAMP)
	$(PIP) freeze --exclude-editable | sed 's/+cpu$$//' > .ci/constraints.txt

clean:
	rm -rf outputs multirun .pytest_cache
