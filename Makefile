# fpcontrol developer entry points. Everything runs inside .venv/ in the repository root.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: install test lint bench clean report sources docs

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

test: $(STAMP) $(SOURCES)/.fetched lint
	$(PY) -m pytest -q

# Peers (cvxpy, clarabel, daqp, do-mpc, magpylib) come from the bench extra, not the runtime
# package. Writes benchmarks/results.json and benchmarks/RESULTS.md; no timing is asserted.
bench: $(STAMP)
	$(VENV)/bin/pip install --quiet -e '.[bench]'
	$(PY) benchmarks/run.py

# Design reports: reports/<design>/report.html and report.pdf for every design in designs/.
# REPORT_RUNS sets the Monte Carlo runs per design.
REPORT_RUNS ?= 100
report: $(STAMP)
	@for d in designs/*.toml; do \
		$(VENV)/bin/fpcontrol report "$$d" --runs $(REPORT_RUNS) || exit 1; \
	done

# The documentation site in site/: getting started, physics and conventions, the example
# notebooks executed, and the API reference generated from the numpydoc docstrings.
docs: $(STAMP)
	$(VENV)/bin/pip install --quiet -e '.[docs]'
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .hypothesis site
