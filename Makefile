# fpcontrol developer entry points. Everything runs inside .venv/ in the repository root.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: install test lint bench clean report

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

lint: $(STAMP)
	$(PY) -m ruff check fpcontrol tests benchmarks designs _build_designs.py

test: $(STAMP) lint
	$(PY) -m pytest -q

# Peers (cvxpy, clarabel, daqp, do-mpc, magpylib) come from the bench extra, not the runtime
# package. Writes benchmarks/results.json and benchmarks/RESULTS.md; no timing is asserted.
bench: $(STAMP)
	$(VENV)/bin/pip install --quiet -e '.[bench]'
	$(PY) benchmarks/run.py

# Design reports: reports/<design>/report.html and report.pdf for every design in designs/.
# REPORT_RUNS sets the Monte Carlo runs per design; REPORT_JOBS how many designs run at once
# (default: one per core). Fails when any report fails.
REPORT_RUNS ?= 100
REPORT_JOBS ?= $(shell nproc 2>/dev/null || echo 2)
report: $(STAMP)
	@ls designs/*.toml | xargs -P $(REPORT_JOBS) -I{} $(VENV)/bin/fpcontrol report {} --runs $(REPORT_RUNS)

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .hypothesis
