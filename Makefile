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

# The main job on the bundled EV powertrain: synthesize -> check -> verify (tip-out, sine) -> compare -> a short
# Monte Carlo (20 noise seeds on the nominal plant) -> report. The runs after the synthesis are independent and run
# two at a time (demo-runs). A violated certificate makes `verify` exit 1; the demo goes on to the report, which
# shows it.
DEMO := out/demo
DEMO_SCENARIOS := tip-out sine
DEMO_RUNS := demo-monte-carlo demo-check $(DEMO_SCENARIOS:%=demo-verify-%) $(DEMO_SCENARIOS:%=demo-compare-%)
.PHONY: $(DEMO_RUNS)

demo: $(STAMP)
	$(BIN)/hybridcert synthesize -o $(DEMO)/gains.yaml
	$(MAKE) --no-print-directory -j2 -O $(DEMO_RUNS)
	$(BIN)/hybridcert report $(DEMO)/gains.yaml $(DEMO_SCENARIOS:%=--verification $(DEMO)/verify-%) \
		$(DEMO_SCENARIOS:%=--compare $(DEMO)/compare-%) --monte-carlo $(DEMO)/monte-carlo --out $(DEMO)/report.html

demo-check:
	$(BIN)/hybridcert check $(DEMO)/gains.yaml
$(DEMO_SCENARIOS:%=demo-verify-%): demo-verify-%:
	-$(BIN)/hybridcert verify $(DEMO)/gains.yaml --scenario $* --out $(DEMO)/verify-$*
$(DEMO_SCENARIOS:%=demo-compare-%): demo-compare-%:
	$(BIN)/hybridcert compare $(DEMO)/gains.yaml --scenario $* --out $(DEMO)/compare-$*
demo-monte-carlo:
	-$(BIN)/hybridcert verify $(DEMO)/gains.yaml --scenario tip-out --monte-carlo 20 --fraction 0 --workers 2 \
		--out $(DEMO)/monte-carlo

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/python scripts/bench_simulate.py
	$(BIN)/python scripts/bench_synthesis.py
	$(BIN)/python scripts/bench_observer.py
	$(BIN)/python scripts/bench_codegen.py

clean:
	rm -rf $(VENV) out .pytest_cache
