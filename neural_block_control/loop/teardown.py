"""A bound on how long a process may take to tear down after its work is done.

rclpy's node and context teardown (destroy_node, rcl shutdown) calls into the middleware with
Python's GIL held, and it has been seen to hang there after a run (docs/benchmarks.md,
"Node teardown"). No Python thread can act while the GIL is held, so the bound is kept by the
kernel and by faulthandler's C thread, neither of which needs it:

- after `dump_after` s every thread's traceback is written to stderr (the node's log), so the
  hang says where it is;
- after `limit` s the interval timer's SIGALRM, at its default action, ends the process. Its
  exit status is then EXIT_TEARDOWN_HUNG as `subprocess.Popen.returncode` reports it, which
  nothing else in a node's life produces: a run that reads it knows the node's work was done.
"""
from __future__ import annotations

import faulthandler
import signal
import sys
from contextlib import contextmanager
from typing import Iterator

#: s after which a teardown that has not returned dumps every thread's traceback
TEARDOWN_DUMP_S = 2.0
#: s after which it ends the process: before `nbc run` escalates its SIGINT (after 3 s)
TEARDOWN_LIMIT_S = 2.5
#: Popen.returncode of a process ended by TEARDOWN_LIMIT_S (killed by its own SIGALRM)
EXIT_TEARDOWN_HUNG = -int(signal.SIGALRM)


@contextmanager
def bounded_teardown(dump_after: float = TEARDOWN_DUMP_S, limit: float = TEARDOWN_LIMIT_S) -> Iterator[None]:
    """Run the enclosed teardown with the two deadlines of the module docstring; both are
    cancelled when it returns or raises in time. Main thread only (signals)."""
    if not 0.0 < dump_after < limit:
        raise ValueError(f"bounded_teardown: need 0 < dump_after < limit, got {dump_after}, {limit}")
    sys.stdout.flush()  # what the node printed is in its log even if the limit ends it
    sys.stderr.flush()
    previous = signal.signal(signal.SIGALRM, signal.SIG_DFL)
    faulthandler.dump_traceback_later(dump_after, exit=False)
    signal.setitimer(signal.ITIMER_REAL, limit)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        faulthandler.cancel_dump_traceback_later()
        signal.signal(signal.SIGALRM, previous)
