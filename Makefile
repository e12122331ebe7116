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

demo: $(STAMP)
	$(BIN)/python scripts/demo.py --out results/demo

test: $(STAMP)
	$(BIN)/ruff check darkhole_ros scripts test
	$(BIN)/python -m pytest -q test

benchmark: $(STAMP)
	$(BIN)/python scripts/benchmark_optics.py

clean:
	rm -rf $(VENV) results build install log
