# Two entry points: `make demo` and `make test`. Each creates .venv and installs
# everything into it when it is missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# DDS must never multicast off this machine: the value of darkhole_ros/environment.py (LOCALHOST),
# for every command below (msg_docs/README.md).
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST

.PHONY: demo test test-slow lint benchmark wfsc-results policy rl-results rl-critic venv clean

venv: $(STAMP)

$(STAMP): requirements.txt setup.py
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	$(BIN)/pip install -r requirements.txt
	$(BIN)/pip install --no-deps -e .
	touch $(STAMP)

# One PWP+EFC episode through ROS 2 (bench, estimator, controller, recorder as separate
# processes): contrast per step printed, bag + results.json + figure in results/demo.
# It deletes the previous results/demo first (run_loop never overwrites a result), and says so.
demo: $(STAMP)
	@echo "make demo: deleting results/demo (the previous demo) and running it again"
	rm -rf results/demo
	$(BIN)/python scripts/run_loop.py --controller efc --episodes 1 --seed-start 0 --out results/demo
	$(BIN)/python scripts/evaluate.py --compare results/demo/results.json --plot results/demo/contrast.png
	$(BIN)/python scripts/demo.py --out results/demo

# Two pytest-xdist workers (test/conftest.py gives each its own DDS domains); PYTEST_WORKERS=0
# runs the suite in one process.
PYTEST_WORKERS ?= 2
test: $(STAMP)
	$(BIN)/ruff check darkhole_ros scripts test launch
	$(BIN)/python -m pytest -q test -m "not slow" -n $(PYTEST_WORKERS) --durations=12

# The studies marked slow (test/test_hosts.py: hosts as network namespaces, needs root); .ci/run runs both
test-slow: $(STAMP)
	$(BIN)/python -m pytest -q test -m slow

# The four benchmarks print their figures and each writes its ratio rows to a JSON fragment in
# $(BENCHMARK); the last command renders them as README.md's one table between its
# benchmark:begin/end markers (darkhole_ros/benchmarks/table.py). Run it on an idle machine.
BENCHMARK := results/benchmark
benchmark: $(STAMP)
	$(BIN)/python scripts/benchmark_optics.py --table $(BENCHMARK)/optics.json
	$(BIN)/python scripts/benchmark_wfsc.py --table $(BENCHMARK)/wfsc.json
	$(BIN)/python scripts/benchmark_ros.py --steps 200 --table $(BENCHMARK)/ros.json
	$(BIN)/python scripts/benchmark_rl.py --table $(BENCHMARK)/rl.json
	$(BIN)/python scripts/benchmark_table.py $(BENCHMARK)/optics.json $(BENCHMARK)/wfsc.json \
		$(BENCHMARK)/ros.json $(BENCHMARK)/rl.json --readme README.md

# The shipped RL policy, from nothing but the repository: SAC from the reward with
# config/sac.yaml on the default bench (about 20 min on one core of a 2-core VM), exported
# to the package data, its training curve to docs/rl_training_curve.png. Resumable: rerun
# after an interruption.
policy: $(STAMP)
	OPENBLAS_NUM_THREADS=1 $(BIN)/python scripts/train.py --run-dir runs/policy --no-progress \
		--export darkhole_ros/data/sac_policy.zip
	cp runs/policy/curve.png docs/rl_training_curve.png

# The README's RL tables and figures: the shipped policy against PWP+EFC on the default bench
# (100 seeds, noiseless, SNR 30, SNR 10; about 1 min), docs/rl_results.md, docs/rl_targets.md,
# docs/rl_comparison.png, and the training curve of the plain runs (their eval.csv kept in
# docs/; runs/policy's curve is copied to docs/ by make policy).
RL := results/rl
rl-results: $(STAMP)
	@echo "make rl-results: deleting $(RL) (evaluate never overwrites a result) and running it again"
	rm -rf $(RL)
	for snr in inf 30 10; do \
		$(EVALUATE) --controller efc --snr $$snr --label "PWP+EFC, SNR $$snr" --out $(RL)/efc_snr$$snr.json; \
		$(EVALUATE) --controller rl --snr $$snr --label "RL (shipped), SNR $$snr" --out $(RL)/rl_snr$$snr.json; \
	done
	$(EVALUATE) --controller efc_perfect --label "perfect-estimation EFC" --out $(RL)/perfect_snrinf.json
	$(BIN)/python scripts/evaluate.py --compare $(RL)/efc_snrinf.json $(RL)/rl_snrinf.json $(RL)/efc_snr30.json \
		$(RL)/rl_snr30.json $(RL)/efc_snr10.json $(RL)/rl_snr10.json $(RL)/perfect_snrinf.json \
		--table $(RL)/table.md --plot docs/rl_comparison.png
	{ echo "# RL: 100-seed tables (make rl-results; see README, \"RL results\")"; echo; \
		cat $(RL)/table.md; } > docs/rl_results.md
	$(BIN)/python scripts/rl_targets.py --floor $(RL)/perfect_snrinf.json \
		--pair inf $(RL)/rl_snrinf.json $(RL)/efc_snrinf.json --pair 30 $(RL)/rl_snr30.json $(RL)/efc_snr30.json \
		--pair 10 $(RL)/rl_snr10.json $(RL)/efc_snr10.json --out docs/rl_targets.md
	$(BIN)/python scripts/rl_curve.py docs/rl_training_curve_plain.png "before the fix=docs/rl_plain_before_fix.csv" \
		"gamma 0=docs/rl_plain_gamma0_step5.csv" "gamma 0, 4 updates per interaction=docs/rl_plain_utd4.csv" \
		"gamma 0, rate to 10 %=docs/rl_plain_decay.csv" \
		"gamma 0, rate to 10 %, width held=docs/rl_plain_fixed.csv" \
		"the same, field basis, no offset, one env=docs/rl_plain_field.csv" \
		"the same, four envs (sac_plain.yaml)=docs/rl_plain_field_n4.csv"

# Why the residual critics diverged: offline policy evaluation of PWP+EFC's transitions,
# bootstrapped past the fifth step or not (docs/rl_critic.md; 21 min on one core, 35 min with the other busy).
rl-critic: $(STAMP)
	OPENBLAS_NUM_THREADS=1 $(BIN)/python scripts/critic_divergence.py --out docs/rl_critic.md

# The README's PWP + EFC tables and figures (100 seeds each, about a minute): JSONs in
# results/wfsc, docs/wfsc_results.md, docs/wfsc_comparison.png, docs/wfsc_state.png.
EVALUATE := $(BIN)/python scripts/evaluate.py --episodes 100 --seed-start 0 --no-progress
WFSC := results/wfsc
wfsc-results: $(STAMP)
	@echo "make wfsc-results: deleting $(WFSC) (evaluate never overwrites a result) and running it again"
	rm -rf $(WFSC)
	$(EVALUATE) --controller efc --label "PWP+EFC" --out $(WFSC)/efc_snrinf.json --state-plot docs/wfsc_state.png
	$(EVALUATE) --controller efc --label "PWP+EFC (relinearised probe model)" --probe-model relinearised \
		--out $(WFSC)/efc_relinearised_snrinf.json
	$(EVALUATE) --controller efc_perfect --label "perfect-estimation EFC" --out $(WFSC)/perfect_snrinf.json
	$(EVALUATE) --controller efc --label "PWP+EFC, SNR 100" --snr 100 --out $(WFSC)/efc_snr100.json
	$(EVALUATE) --controller efc --label "PWP+EFC, SNR 30" --snr 30 --out $(WFSC)/efc_snr30.json
	$(EVALUATE) --controller efc --label "PWP+EFC, SNR 10" --snr 10 --out $(WFSC)/efc_snr10.json
	$(EVALUATE) --controller efc --label "PWP+EFC, basis: active" --basis active --out $(WFSC)/efc_active.json
	$(EVALUATE) --controller efc --label "PWP+EFC (relinearised), basis: active" --basis active \
		--probe-model relinearised --out $(WFSC)/efc_relinearised_active.json
	$(EVALUATE) --controller efc_perfect --label "perfect-estimation EFC, basis: active" --basis active \
		--out $(WFSC)/perfect_active.json
	for model in ideal physical; do \
		$(EVALUATE) --controller efc --label "PWP+EFC" --coronagraph $$model --out $(WFSC)/efc_$$model.json; \
		$(EVALUATE) --controller efc_perfect --label "perfect-estimation EFC" --coronagraph $$model \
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
