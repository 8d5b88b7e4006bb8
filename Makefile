# fpcontrol developer entry points. Everything runs inside .venv/ in the repository root.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: install test lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

lint: $(STAMP)
	$(PY) -m ruff check fpcontrol tests benchmarks designs

test: $(STAMP) lint
	$(PY) -m pytest -q

# Peers (cvxpy, clarabel, daqp, do-mpc, magpylib) come from the bench extra, not the runtime
# package. Writes benchmarks/results.json and benchmarks/RESULTS.md; no timing is asserted.
bench: $(STAMP)
	$(VENV)/bin/pip install --quiet -e '.[bench]'
	$(PY) benchmarks/run.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .hypothesis
