# Everything is set up by these targets on a fresh machine with Python 3.11, git and make.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   ?= .venv
BIN    := $(VENV)/bin
OUT    ?= runs/latest
# The code the benchmarks compare against (make bench): the engine before its speed work.
BASELINE ?= 50e4cc9

.PHONY: run survey test test-slow test-all check bench bench-all results clean

$(BIN)/fleet: pyproject.toml
	@test -n "$(PYTHON)" || { echo "error: no python3.11 on PATH; set PYTHON=/path/to/python3.11"; exit 1; }
	@$(PYTHON) -c 'import sys; sys.exit(sys.version_info < (3, 11))' || { echo "error: $(PYTHON) is older than Python 3.11; set PYTHON=/path/to/python3.11"; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	@touch $@

## run: the main job, a live two-vehicle cooperative survey with the dashboard, results in $(OUT)
run: $(BIN)/fleet
	$(BIN)/fleet up configs/two_vehicles.toml --out $(OUT)

## survey: the same mission in one process, deterministic and as fast as the CPU allows
survey: $(BIN)/fleet
	$(BIN)/fleet run configs/two_vehicles.toml --out runs/survey

## test: the test suite without the end-to-end runs marked slow (under 15 minutes on 2 cores)
test: $(BIN)/fleet
	$(BIN)/python -m pytest -m "not slow"

## test-slow: the end-to-end runs (real processes, MAVLink, crashes, namespaces, browsers), with the 20 slowest listed; CI runs them too
test-slow: $(BIN)/fleet
	$(BIN)/python -m pytest -m slow --durations=20

## test-all: everything, as CI runs it
test-all: test test-slow

## check: lint and type-check the packages
check: $(BIN)/fleet
	$(BIN)/ruff check fleet vehicle_agent channel_emulator shoreside simulation commands tests bench scripts
	$(BIN)/mypy fleet vehicle_agent channel_emulator shoreside simulation commands

## bench: the speed goals before ($(BASELINE), checked out under bench/out) and after, in one run; JSON under bench/out
bench: $(BIN)/fleet
	$(BIN)/python -m bench.before_after --baseline $(BASELINE)

## bench-all: every benchmark of the current code in turn (the dashboard's needs chromium), JSON under bench/out
bench-all: $(BIN)/fleet
	$(BIN)/python -m bench.run_all

## results: regenerate docs/results.md (SCHEDULER=tcp://HOST:8786: the missions on that running Dask cluster)
results: $(BIN)/fleet
	$(BIN)/python scripts/make_results.py $(if $(SCHEDULER),--scheduler $(SCHEDULER))

clean:
	rm -rf $(VENV) runs .pytest_cache .mypy_cache .ruff_cache
