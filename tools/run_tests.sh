#!/usr/bin/env bash
# Runs the test suite; pytest's "no tests collected" (exit 5) is a failure, not a pass.
#
#   tools/run_tests.sh            everything, in three phases:
#                                 1. the tests without ROS (the unit layer and the slow in-process
#                                    runs), spread over the machine's cores (pytest-xdist; a
#                                    worker that runs out steals the other's queued tests);
#                                 2. the ROS tests not marked `timing`, ROS_TEST_WORKERS (2) at a
#                                    time, a module to a worker (its module fixtures run once):
#                                    lockstep runs, bags, the command line, each in a domain of
#                                    its own (test/ros_helpers.py);
#                                 3. the `timing` ones, one at a time: a realtime loop or a
#                                    wall-clock bound, which a test beside it would load.
#   tools/run_tests.sh ARGS...    one pytest run with ARGS (make test-fast, make soak)
set -uo pipefail
cd "$(dirname "$0")/.."

# Bytecode (the package's, and pytest's rewritten test modules) is kept under .venv/pycache,
# not in the source tree, also where PYTHONDONTWRITEBYTECODE is set: without a cache every
# test run, every pytest worker and every process a test starts compiles everything again.
unset PYTHONDONTWRITEBYTECODE
export PYTHONPYCACHEPREFIX="$PWD/.venv/pycache"

pytest_run() {
  .venv/bin/python -m pytest -q "$@"
  local rc=$?
  if [ "$rc" -eq 5 ]; then
    echo "error: no test was collected ($*)" >&2
    return 1
  fi
  return "$rc"
}

if [ "$#" -gt 0 ]; then
  pytest_run "$@"
  exit $?
fi

pytest_run -n auto --dist worksteal -m "not ros"
first=$?
pytest_run -n "${ROS_TEST_WORKERS:-2}" --dist loadfile -m "ros and not timing"
second=$?
pytest_run -m "ros and timing"
third=$?
[ "$first" -eq 0 ] && [ "$second" -eq 0 ] && [ "$third" -eq 0 ]
