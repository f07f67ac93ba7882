# Two commands do all the set-up on a fresh machine:
#   make repro   create .venv if absent, install, run the whole DVC pipeline on the simulated data
#   make test    create .venv if absent, install, run the tests
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: repro test test-fast lint bench clean-venv

# torch first, pinned to the CPU wheel on this machine's disk: an unpinned torch would pull a CUDA build.
$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

repro: $(STAMP)
	. $(VENV)/bin/activate && dvc repro

test: $(STAMP)
	. $(VENV)/bin/activate && python -m pytest

test-fast: $(STAMP)
	. $(VENV)/bin/activate && python -m pytest -m "not slow"

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

clean-venv:
	rm -rf $(VENV)
