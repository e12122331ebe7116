# Two entry points: `make demo` and `make test`. Each creates .venv and installs
# everything into it when it is missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# DDS must never multicast off this machine (see msg_docs/README.md).
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST

.PHONY: demo test lint benchmark wfsc-results venv clean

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

# The README's PWP + EFC tables and figures (100 seeds each, about a minute): JSONs in
# results/wfsc, docs/wfsc_results.md, docs/wfsc_comparison.png, docs/wfsc_state.png.
EVALUATE := $(BIN)/python scripts/evaluate.py --episodes 100 --seed-start 0 --no-progress
WFSC := results/wfsc
wfsc-results: $(STAMP)
	$(EVALUATE) --controller efc --label "PWP+EFC" --out $(WFSC)/efc_snrinf.json --state-plot docs/wfsc_state.png
	$(EVALUATE) --controller efc --label "PWP+EFC (relinearised probe model)" --probe-model relinearised \
		--out $(WFSC)/efc_relinearised_snrinf.json
	$(EVALUATE) --controller perfect --label "perfect-estimation EFC" --out $(WFSC)/perfect_snrinf.json
	$(EVALUATE) --controller efc --label "PWP+EFC, SNR 100" --snr 100 --out $(WFSC)/efc_snr100.json
	$(EVALUATE) --controller efc --label "PWP+EFC, SNR 30" --snr 30 --out $(WFSC)/efc_snr30.json
	$(EVALUATE) --controller efc --label "PWP+EFC, SNR 10" --snr 10 --out $(WFSC)/efc_snr10.json
	$(EVALUATE) --controller efc --label "PWP+EFC, basis: active" --basis active --out $(WFSC)/efc_active.json
	$(EVALUATE) --controller efc --label "PWP+EFC (relinearised), basis: active" --basis active \
		--probe-model relinearised --out $(WFSC)/efc_relinearised_active.json
	$(EVALUATE) --controller perfect --label "perfect-estimation EFC, basis: active" --basis active \
		--out $(WFSC)/perfect_active.json
	for model in ideal physical; do \
		$(EVALUATE) --controller efc --label "PWP+EFC" --coronagraph $$model --out $(WFSC)/efc_$$model.json; \
		$(EVALUATE) --controller perfect --label "perfect-estimation EFC" --coronagraph $$model \
			--out $(WFSC)/perfect_$$model.json; \
	done
	$(BIN)/python scripts/evaluate.py --compare $(WFSC)/efc_snrinf.json $(WFSC)/efc_relinearised_snrinf.json \
		$(WFSC)/perfect_snrinf.json $(WFSC)/efc_snr30.json $(WFSC)/efc_snr10.json --plot docs/wfsc_comparison.png
	$(BIN)/python scripts/evaluate.py --compare $(WFSC)/efc_snrinf.json $(WFSC)/efc_relinearised_snrinf.json \
		$(WFSC)/perfect_snrinf.json $(WFSC)/efc_snr100.json $(WFSC)/efc_snr30.json $(WFSC)/efc_snr10.json \
		$(WFSC)/efc_active.json $(WFSC)/efc_relinearised_active.json $(WFSC)/perfect_active.json \
		$(WFSC)/efc_ideal.json $(WFSC)/perfect_ideal.json $(WFSC)/efc_physical.json $(WFSC)/perfect_physical.json \
		--table $(WFSC)/table.md
	{ echo "# PWP + EFC: 100-seed tables (make wfsc-results; see README, \"PWP + EFC results\")"; echo; \
		cat $(WFSC)/table.md; } > docs/wfsc_results.md

clean:
	rm -rf $(VENV) results build install log
