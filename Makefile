# The only two commands a newcomer needs: `make run` and `make test`.
# Every target creates .venv and installs the project into it on first use.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DURATION ?= 60

.PHONY: run run-gait test lint bench clean schema model model-gait model-effort browser

# pip's byte-compiling (one file at a time) took half of the install (~30 of ~65 s here), so
# pip does not, and compileall does it on both cores instead. It must be done: where
# PYTHONDONTWRITEBYTECODE is set (this machine's and CI's environment) Python never caches
# what it compiles, and every process the tests start (each service of each `mimics up`)
# paid 2-3 s of CPU compiling numpy, scipy and zenoh's wrappers again
$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --no-compile -e '.[test]'
	-$(BIN)/python -m compileall -q -j 2 $$($(BIN)/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])') common services tests > /dev/null
	@touch $(STAMP)

## run: a realistic all-simulated demo station for DURATION seconds (default 60), recorded
run: $(STAMP)
	$(BIN)/mimics up --duration $(DURATION) --short-protocol

## run-gait: the gait station (a simulated Lokomat, its walker, the gait game), the same way
run-gait: $(STAMP)
	$(BIN)/mimics up --station-type gait --duration $(DURATION) --short-protocol

## test: lint, then unit, conformance, integration and browser tests on two workers (an idle
## worker takes the other's remaining tests; the longest start first: tests/conftest.py);
## then the two
## end-to-end stations (arm and gait, at 4x real time), one per worker, after everything else
## (each needs about a core; --dist loadfile keeps a station's module, and its one shared
## run, on one worker)
test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q -n 2 --dist worksteal -m "not station"
	$(BIN)/python -m pytest -q -n 2 --dist loadfile -m station tests/integration

## browser: Debian's chromium and its chromedriver, for tests/browser (apt, when absent)
browser:
	@if [ -x /usr/bin/chromium ] && [ -x /usr/bin/chromedriver ]; then \
		echo "browser: $$(/usr/bin/chromium --version 2>/dev/null)"; \
	else \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver; \
	fi

lint: $(STAMP)
	$(BIN)/ruff check .

## bench: benchmarks, printing tables and writing JSON to bench-results/
bench: $(STAMP)
	$(BIN)/python tests/bench/bus.py --out bench-results/bus.json
	$(BIN)/python tests/bench/acquisition.py --out bench-results/acquisition.json
	$(BIN)/python tests/bench/haptics.py --out bench-results/haptics.json
	$(BIN)/python tests/bench/intention.py --out bench-results/intention.json
	$(BIN)/python tests/bench/gait.py --out bench-results/gait.json
	$(BIN)/python tests/bench/estimator.py --out bench-results/estimator.json
	$(BIN)/python tests/bench/mlp.py --out bench-results/mlp.json
	$(BIN)/python tests/bench/hr_model.py --out bench-results/hr_model.json
	$(BIN)/python tests/bench/band.py --out bench-results/band.json
	$(BIN)/python tests/bench/fuzzy_step.py --out bench-results/fuzzy_step.json
	$(BIN)/python tests/bench/rl.py --out bench-results/rl.json
	$(BIN)/python tests/bench/loop.py --out bench-results/loop.json
	$(BIN)/python tests/bench/lab.py --out bench-results/lab.json
	$(BIN)/python tests/bench/browser.py --out bench-results/browser.json
	$(BIN)/python tests/bench/effort_rl.py
	$(BIN)/python tests/bench/evaluate_loop_gait.py --out bench-results/evaluate_loop_gait.json

## model: rebuild the state estimator's packaged default model from simulated subjects
## (8 healthy, 8 subacute, 12 chronic; seeded, ~4 min on 2 cores)
MODEL_DATA := build/model-data
model: $(STAMP)
	$(BIN)/mimics simulate-dataset --subjects 8 --population healthy --seed 2 --workers 2 --out $(MODEL_DATA)/healthy
	$(BIN)/mimics simulate-dataset --subjects 8 --population subacute --seed 2 --workers 2 --out $(MODEL_DATA)/subacute
	$(BIN)/mimics simulate-dataset --subjects 12 --population chronic --seed 1 --workers 2 --out $(MODEL_DATA)/chronic
	$(BIN)/mimics evaluate $(MODEL_DATA)/healthy $(MODEL_DATA)/subacute $(MODEL_DATA)/chronic --workers 2
	$(BIN)/mimics train $(MODEL_DATA)/healthy $(MODEL_DATA)/subacute $(MODEL_DATA)/chronic \
		--method kalda --vote --group all --out services/state_estimator/models/default.npz

## model-gait: rebuild the gait station's packaged estimator model (8 healthy, 8 subacute,
## 12 chronic walkers; services/state_estimator/README.md, "The gait station")
GAIT_DATA := build/gait-data
model-gait: $(STAMP)
	$(BIN)/mimics simulate-dataset --station-type gait --subjects 8 --population healthy --seed 2 --workers 2 --out $(GAIT_DATA)/healthy
	$(BIN)/mimics simulate-dataset --station-type gait --subjects 8 --population subacute --seed 2 --workers 2 --out $(GAIT_DATA)/subacute
	$(BIN)/mimics simulate-dataset --station-type gait --subjects 12 --population chronic --seed 1 --workers 2 --out $(GAIT_DATA)/chronic
	$(BIN)/mimics train $(GAIT_DATA)/healthy $(GAIT_DATA)/subacute $(GAIT_DATA)/chronic \
		--method adim --vote --group all --out services/state_estimator/models/gait.npz

## model-effort: rebuild the effort-driven RL agent's packaged policy (~100 s)
model-effort: $(STAMP)
	$(BIN)/mimics rl-train --task effort -o services/rl_agent/models/effort.npz

schema: $(STAMP)
	$(BIN)/mimics schema

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache bench-results build
