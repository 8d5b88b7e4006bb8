# fpcontrol developer entry points. Everything runs inside .venv/ in the repository root.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: install test test-slow test-all lint bench clean report sources docs fuzz

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

# DAQP's C sources (its sdist, the version installed in the venv): the C export copies them
# into every MPC/NMPC library it writes; fpcontrol looks for them here (and in
# ~/.cache/fpcontrol/sources). Not committed: fetched by pip from the package index.
SOURCES := $(VENV)/share/fpcontrol/sources
$(SOURCES)/.fetched: $(STAMP)
	mkdir -p $(SOURCES)
	$(PY) -m pip download --quiet --no-deps --no-binary daqp -d $(SOURCES) \
		"daqp==$$($(PY) -c 'import importlib.metadata as m; print(m.version("daqp"))')"
	touch $@

sources: $(SOURCES)/.fetched

lint: $(STAMP)
	$(PY) -m ruff check fpcontrol tests benchmarks designs docs/examples _build_designs.py

# `make test`: lint and the suite without the end-to-end tests marked `slow` (whole gates over
# every shipped design, C builds of every controller, every shipped report; about
# 10 minutes on 2 cores). `make test-slow` runs those; `make test-all` both. CI runs both.
test: $(STAMP) $(SOURCES)/.fetched lint
	$(PY) -m pytest -q -m "not slow"

test-slow: $(STAMP) $(SOURCES)/.fetched
	$(PY) -m pytest -q -m slow

test-all: $(STAMP) $(SOURCES)/.fetched lint
	$(PY) -m pytest -q

# Hostile input (issue 20): 100 000 generated design files and 2 000 command lines with a fixed
# seed; prints how many loaded, were refused in one line, and the defects (uncaught exceptions,
# non-finite results, bad messages, hangs), and fails on any defect. About 30 min on one core.
FUZZ_CASES ?= 100000
FUZZ_CLI ?= 2000
FUZZ_SEED ?= 20
fuzz: $(STAMP)
	$(PY) tests/fuzz_designs.py --cases $(FUZZ_CASES) --cli $(FUZZ_CLI) --seed $(FUZZ_SEED)

# Peers (cvxpy, clarabel, daqp, do-mpc, magpylib) come from the bench extra, not the runtime
# package. Writes benchmarks/results.json and benchmarks/RESULTS.md; no timing is asserted.
bench: $(STAMP)
	$(VENV)/bin/pip install --quiet -e '.[bench]'
	$(PY) benchmarks/run.py

# Design reports: reports/<design>/report.html and report.pdf for every design in designs/.
# REPORT_RUNS sets the Monte Carlo runs per design; REPORT_JOBS how many designs run at once
# (default: one per core); every PDF must pass the layout check. Fails when any report fails.
REPORT_RUNS ?= 100
REPORT_JOBS ?= $(shell nproc 2>/dev/null || echo 2)
report: $(STAMP)
	@ls designs/*.toml | xargs -P $(REPORT_JOBS) -I{} $(VENV)/bin/fpcontrol report {} --runs $(REPORT_RUNS) --strict-layout

# The documentation site in site/: getting started, physics and conventions, the example
# notebooks executed, and the API reference generated from the numpydoc docstrings.
docs: $(STAMP)
	$(VENV)/bin/pip install --quiet -e '.[docs]'
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .hypothesis site
