# riskgame — make demo | make test | make bench | make reproduce
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
PYTEST_ARGS ?=

.PHONY: all install demo lint test test-all bench schema reproduce clean

all: test

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/riskgame demo

lint: $(STAMP)
	$(BIN)/ruff check .

# CI-sized: slow end-to-end tests are deselected here; `make test-all` runs them.
test: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow" $(PYTEST_ARGS)

test-all: $(STAMP)
	$(BIN)/python -m pytest -q $(PYTEST_ARGS)

bench: $(STAMP)
	$(BIN)/python -m benchmarks.run

# JSON Schema of the Zenoh messages, generated from their msgspec types (service/codec.py);
# tests/service/test_codec_types.py fails until the committed files match.
schema: $(STAMP)
	$(BIN)/python -m riskgame.service.codec --write-schema docs/contracts/schema

# The paper's experiments on the full grids, on a local Dask cluster of 2 workers (about 40 min on
# 2 cores; the safety stress test adds 852 runs, about 2.4 h of run time, 1.2 h on 2 workers), with the paper's zeta -> theta line (the humans' true theta and the estimates; see
# docs/results/index.md), then theta-vs-cmetric again with the shipped map. Reports and figures in
# docs/results/, the per-cell cache in out/ (a rerun resumes from it).
REPRODUCE = $(BIN)/riskgame reproduce --grid full --cache out/reproduce-cache
reproduce: $(STAMP)
	$(REPRODUCE) all --map models/data/risk_map_paper_prior.json --out docs/results
	$(REPRODUCE) theta-vs-cmetric --out docs/results/shipped-map

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
