#!/usr/bin/env bash
# Runs the test suite; pytest's "no tests collected" (exit 5) is a failure, not a pass.
#
#   tools/run_tests.sh            everything, in two phases:
#                                 1. the ROS tests not marked `timing`, ROS_TEST_WORKERS (2) at a
#                                    time, a module to a worker (its module fixtures run once):
#                                    lockstep runs, bags, the command line, each in a domain of
#                                    its own (test/ros_helpers.py); with them the tests without
#                                    ROS marked `wallclock` (a watchdog, a deadline);
#                                 2. the `timing` ones, one at a time: a realtime loop or a
#                                    wall-clock bound, which a test beside it would load. Beside
#                                    them, the other tests without ROS (the unit layer and the
#                                    slow in-process runs) over every core in the idle scheduling
#                                    class (SCHED_IDLE, `chrt --idle`): they take only what the
#                                    realtime loops leave, about half of the cores; their report
#                                    follows the timing phase's.
#                                 NBC_TEST_SERIAL=1 runs the tests without ROS first instead,
#                                 on their own (also where the idle class is not available).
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

WITHOUT_ROS=(-n auto --dist worksteal -m "not ros and not wallclock")
serial=0
if [ "${NBC_TEST_SERIAL:-0}" = 1 ] || ! chrt --idle 0 true 2>/dev/null; then
  serial=1
  pytest_run "${WITHOUT_ROS[@]}"
  first=$?
fi
pytest_run -n "${ROS_TEST_WORKERS:-2}" --dist loadfile -m "(ros and not timing) or wallclock"
second=$?
if [ "$serial" = 0 ]; then
  beside=$(mktemp)
  # a process group of its own (setsid), stopped with this script if it is interrupted
  chrt --idle 0 setsid --wait bash tools/run_tests.sh "${WITHOUT_ROS[@]}" > "$beside" 2>&1 &
  pid=$!
  trap 'kill -- -"$pid" 2>/dev/null; rm -f "$beside"' EXIT
  trap 'exit 130' INT TERM
  echo "the tests without ROS run beside the timing phase, in the idle scheduling class; their report follows"
fi
pytest_run -m "ros and timing"
third=$?
if [ "$serial" = 0 ]; then
  wait "$pid"
  first=$?
  echo "the tests without ROS (beside the timing phase):"
  cat "$beside"
fi
[ "$first" -eq 0 ] && [ "$second" -eq 0 ] && [ "$third" -eq 0 ]
