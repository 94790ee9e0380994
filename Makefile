# Two commands a user needs: `make demo` and `make test`. Both create .venv/ when needed.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
OUT    ?= results/paper

.PHONY: setup demo simulate test test-fast bench compare clean

setup: $(STAMP)

# Re-install only when the pinned requirements or the package metadata change.
$(STAMP): requirements.txt setup.py setup.cfg package.xml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.txt
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	@# the console scripts live in lib/neural_block_control/ (where `ros2 run` looks); nbc is
	@# also put on the PATH of the activated venv
	@ln -sf ../lib/neural_block_control/nbc $(VENV)/bin/nbc
	@touch $(STAMP)

# The N-joint plant's compiled sub-step (sim_plant/native/substep.cpp on Pinocchio's headers):
# 1-3 minutes of g++, once per source and Pinocchio version. Without it the plant integrates in
# Python, the same scheme, about twice as slow on a 6-joint arm.
setup: native
.PHONY: native
native: $(STAMP)
	@$(PY) tools/build_native.py

# The paper's experiment over ROS 2: plant, reference generators and controllers as processes.
demo: setup
	$(PY) -m neural_block_control run --experiment paper --controller neural --mode lockstep --out $(OUT)

# The same experiment in one process (no DDS).
simulate: setup
	$(PY) -m neural_block_control simulate --experiment paper --controller neural --out $(OUT)

compare: setup
	$(PY) -m neural_block_control compare --experiment paper --out results/compare

# Everything: the ROS layer (real nodes over DDS) two tests at a time, then those judged on
# their timing one at a time, with the tests without ROS beside them in the idle scheduling
# class, on the cores the realtime loops leave (tools/run_tests.sh; NBC_TEST_SERIAL=1: one
# phase after the other).
test: setup
	bash tools/run_tests.sh

# The unit layer only: no rclpy, no processes, seconds (over all cores). The fuzz module's tests
# are all slow: it is not collected, and hypothesis's plugin not loaded (0.25 s a process).
# worksteal: a worker that runs out takes tests queued for the other (the heavy ones are uneven).
test-fast: setup
	bash tools/run_tests.sh -n auto --dist worksteal -m "not ros and not slow" -p no:hypothesispytest --ignore=test/test_codec_fuzz.py

bench: setup
	$(PY) tools/bench.py

clean:
	rm -rf build install log results .pytest_cache

# The soak (not in `make test`): 30 min simulated in lockstep, 5 min in realtime, resident
# memory and latency watched over time (tools/soak.py; docs/benchmarks.md, "Soak"). Then the
# codec's fuzz test with a raised count: SOAK_FUZZ_MESSAGES mutated messages per message kind
# (five kinds: 100,000 in all by default; test/test_codec_fuzz.py reads NBC_FUZZ_MESSAGES).
SOAK_OUT        ?= results/soak
SOAK_LOCKSTEP   ?= 1800
SOAK_REALTIME   ?= 300
SOAK_FUZZ_MESSAGES ?= 20000
.PHONY: soak
soak: setup
	$(PY) tools/soak.py --out $(SOAK_OUT) --lockstep $(SOAK_LOCKSTEP) --realtime $(SOAK_REALTIME)
	NBC_FUZZ_MESSAGES=$(SOAK_FUZZ_MESSAGES) bash tools/run_tests.sh -s test/test_codec_fuzz.py
