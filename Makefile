# kbplan: the two commands a new user needs are `make demo` and `make test`.
# Both create (or reuse) the virtual environment .venv and install the project into it.

PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
DOCS_STAMP := $(VENV)/.docs-installed
export MPLBACKEND := Agg

.PHONY: all install demo test test-all regress regress-update bench compare workspace lint \
	mutation docs report-check clean

all: test

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test]"
	@touch $(STAMP)

install: $(STAMP)

## plan the paper's obstacle scenario (Sec. 4.2): HDF5 result and figures under results/
demo: $(STAMP)
	$(BIN)/kbplan validate scenarios/*.yaml
	$(BIN)/kbplan solve scenarios/paper_no_obstacles.yaml --no-plots --quiet --force
	$(BIN)/kbplan solve scenarios/paper_static_obstacles.yaml --force \
		--reference results/paper_no_obstacles/ddp.h5

## the demo's plan as one HTML page, opened in headless Chromium (installed by apt-get when
## missing): fails unless the 3D scene and the tables render with no console error
report-check: $(STAMP)
	$(BIN)/python tools/report_check.py results/paper_static_obstacles/ddp.h5 \
		--page results/paper_static_obstacles/report.html

## the test suite (physics, solver, CLI, bad input) and the CI regression suite (a test per
## case, tests/test_regression_cases.py); the tests run on TEST_JOBS processes, a test file
## each at a time (its module fixtures solve once)
TEST_JOBS ?= 2
test: $(STAMP)
	$(BIN)/python -m pytest -q -n $(TEST_JOBS) --dist loadfile

## everything, the slow tests and the slow regression cases too
test-all: $(STAMP)
	$(BIN)/python -m pytest -q -m "" -n $(TEST_JOBS) --dist loadfile

regress: $(STAMP)
	$(BIN)/kbplan regress --all

regress-update: $(STAMP)
	$(BIN)/kbplan regress --all --update

## speed figures: DDP (and Ipopt beside it) on the paper's scenarios
bench: $(STAMP)
	$(BIN)/python -m kbplan.bench

## the paper's Sec. 4.3: DDP against Ipopt on the DAE
compare: $(STAMP)
	$(BIN)/kbplan compare ddp ddp:fixed ipopt ipopt:dae_index1 ipopt:baumgarte --force \
		--scenario scenarios/paper_ipopt_comparison.yaml

## tasks across the workspace, as a user writes them, planned and verified on the Dask sweep
## (long; not in test): SEED, COUNT, WORKERS choose (python -m kbplan.workspace --help);
## HORIZON_FACTOR=1.5: each task's horizon 1.5 x its sway-limited move time instead of 5 s
SEED    ?= 2026
COUNT   ?= 60
WORKERS ?= 2
HORIZON_FACTOR ?=
workspace: $(STAMP)
	$(BIN)/python -m kbplan.workspace --seed $(SEED) --count $(COUNT) --workers $(WORKERS) \
		$(if $(HORIZON_FACTOR),--horizon-factor $(HORIZON_FACTOR))

## mutation testing: single-line bugs, each in a scratch copy, against pytest (long; not in test)
mutation: $(STAMP)
	$(BIN)/python tools/mutation.py

lint: $(STAMP)
	$(BIN)/ruff check .

$(DOCS_STAMP): $(STAMP) pyproject.toml
	$(BIN)/python -m pip install --quiet -e ".[docs]"
	@touch $(DOCS_STAMP)

## the documentation site in site/ (README, docs/, API pages from the docstrings); no warning allowed
docs: $(DOCS_STAMP)
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict

clean:
	rm -rf $(VENV) build site *.egg-info .pytest_cache .ruff_cache
