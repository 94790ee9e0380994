# Two commands a user needs: `make demo` and `make test`. Both create .venv/ when needed.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
OUT    ?= results/paper

.PHONY: setup demo test bench compare clean

setup: $(STAMP)

# Re-install only when the pinned requirements or the package metadata change.
$(STAMP): requirements.txt setup.py setup.cfg package.xml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.txt
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	@touch $(STAMP)

demo: setup
	$(VENV)/bin/nbc simulate --experiment paper --controller neural --out $(OUT)

compare: setup
	$(VENV)/bin/nbc compare --experiment paper --out results/compare

test: setup
	bash tools/run_tests.sh

bench: setup
	$(PY) tools/bench.py

clean:
	rm -rf build install log results .pytest_cache
