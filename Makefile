# make demo: set up .venv (if missing) and run the demo on the built-in synthetic clip -> outputs/demo
# make test: set up .venv (if missing) and run the test suite
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip
TORCH  ?= torch==2.13.0
STAMP  := $(VENV)/.installed

.PHONY: setup demo test clean

$(PY):
	$(PYTHON) -m venv $(VENV)

# torch first (the CPU wheel, only when no torch is importable in the venv), then the package and its test extra.
$(STAMP): $(PY) pyproject.toml
	@$(PY) -c "import torch" 2>/dev/null || $(PIP) install -q "$(TORCH)"
	$(PIP) install -q -e '.[test]'
	@touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/torchpose demo output_dir=outputs/demo

test: $(STAMP)
	$(PY) -m pytest -q

clean:
	rm -rf outputs multirun .pytest_cache
