# Two entry points: `make demo` and `make test`. Each creates .venv and installs
# everything into it when it is missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# DDS must never multicast off this machine (see msg_docs/README.md).
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST

.PHONY: demo test lint benchmark venv clean

venv: $(STAMP)

$(STAMP): requirements.txt setup.py
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	$(BIN)/pip install -r requirements.txt
	$(BIN)/pip install --no-deps -e .
	touch $(STAMP)

# One PWP+EFC episode through ROS 2 (bench, estimator, controller, recorder as separate
# processes): contrast per step printed, bag + results.json + figure in results/demo.
demo: $(STAMP)
	rm -rf results/demo
	$(BIN)/python scripts/run_loop.py --controller efc --episodes 1 --seed-start 0 --out results/demo
	$(BIN)/python scripts/evaluate.py --compare results/demo/results.json --plot results/demo/contrast.png
	$(BIN)/python scripts/demo.py --out results/demo

test: $(STAMP)
	$(BIN)/ruff check darkhole_ros scripts test
	$(BIN)/python -m pytest -q test

benchmark: $(STAMP)
	$(BIN)/python scripts/benchmark_optics.py
	$(BIN)/python scripts/benchmark_wfsc.py
	$(BIN)/python scripts/benchmark_ros.py
	$(BIN)/python scripts/benchmark_rl.py

clean:
	rm -rf $(VENV) results build install log
