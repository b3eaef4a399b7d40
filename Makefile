# hybridcert — the two quick-start commands work on a fresh machine: they create .venv when needed.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
PYTEST_ARGS ?= -m "not slow"

.PHONY: install test test-all demo lint bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip setuptools wheel
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest $(PYTEST_ARGS)

test-all: PYTEST_ARGS =
test-all: test

# The main job on the bundled EV powertrain: synthesize -> check -> verify (tip-out, sine) -> compare -> report.
# A violated certificate makes `verify` exit 1; the demo goes on to the report, which shows it.
demo: $(STAMP)
	$(BIN)/hybridcert synthesize -o out/demo/gains.yaml
	$(BIN)/hybridcert check out/demo/gains.yaml
	-$(BIN)/hybridcert verify out/demo/gains.yaml --scenario tip-out --out out/demo/verify-tip-out
	-$(BIN)/hybridcert verify out/demo/gains.yaml --scenario sine --out out/demo/verify-sine
	$(BIN)/hybridcert compare out/demo/gains.yaml --scenario tip-out --out out/demo/compare-tip-out
	$(BIN)/hybridcert compare out/demo/gains.yaml --scenario sine --out out/demo/compare-sine
	$(BIN)/hybridcert report out/demo/gains.yaml --compare out/demo/compare-tip-out --compare out/demo/compare-sine \
		--out out/demo/report.html

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/python scripts/bench_simulate.py
	$(BIN)/python scripts/bench_synthesis.py
	$(BIN)/python scripts/bench_observer.py
	$(BIN)/python scripts/bench_codegen.py

clean:
	rm -rf $(VENV) out .pytest_cache
