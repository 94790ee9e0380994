# Two commands a user needs: `make demo` and `make test`. Both create .venv/ when needed.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
OUT    ?= results/paper

.PHONY: setup demo simulate test bench compare clean

setup: $(STAMP)

# Re-install only when the pinned requirements or the package metadata change.
$(STAMP): requirements.txt setup.py setup.cfg package.xml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.txt
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	@touch $(STAMP)

# The paper's experiment over ROS 2: plant, reference generators and controllers as processes.
# (pip's editable install puts console scripts in .venv/lib/neural_block_control/, the ament
# layout, not in .venv/bin: nbc is invoked as a module.)
demo: setup
	$(PY) -m neural_block_control run --experiment paper --controller neural --mode lockstep --out $(OUT)

# The same experiment in one process (no DDS).
simulate: setup
	$(PY) -m neural_block_control simulate --experiment paper --controller neural --out $(OUT)

compare: setup
	$(PY) -m neural_block_control compare --experiment paper --out results/compare

test: setup
	bash tools/run_tests.sh

bench: setup
	$(PY) tools/bench.py

clean:
	rm -rf build install log results .pytest_cache
