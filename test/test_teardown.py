"""loop/teardown.py: a teardown that hangs with the GIL held (as rclpy's destroy_node into the
middleware) still ends its process, with a traceback and EXIT_TEARDOWN_HUNG, and a teardown
that returns in time leaves nothing armed behind it.

Each case runs in a fresh interpreter: the bound acts on the whole process."""
from __future__ import annotations

import subprocess
import sys
import textwrap
import time

import pytest

from neural_block_control.loop.teardown import EXIT_TEARDOWN_HUNG, bounded_teardown


def _run(body: str, timeout: float = 20.0) -> tuple[subprocess.CompletedProcess, float]:
    code = "from neural_block_control.loop.teardown import bounded_teardown\n" + textwrap.dedent(body)
    t0 = time.monotonic()
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout)
    return done, time.monotonic() - t0


@pytest.mark.wallclock
@pytest.mark.slow
def test_a_teardown_hanging_with_the_gil_held_ends_the_process_with_its_traceback():
    done, wall = _run("""
        import ctypes
        print("work done", flush=False)      # buffered: must still reach the log
        def destroy_node():
            ctypes.PyDLL(None).sleep(30)      # PyDLL keeps the GIL: no Python thread can run
        with bounded_teardown(0.3, 0.6):
            destroy_node()
        print("not reached")
    """)
    assert done.returncode == EXIT_TEARDOWN_HUNG, (done.returncode, done.stderr)
    assert wall < 10.0, wall                     # not the 30 s of the hang
    assert done.stdout == "work done\n"
    assert "Timeout (0:00:00" in done.stderr and "in destroy_node" in done.stderr, done.stderr


@pytest.mark.wallclock
@pytest.mark.slow
def test_a_teardown_in_time_disarms_both_deadlines():
    done, _ = _run("""
        import signal, time
        signal.signal(signal.SIGALRM, lambda *a: print("own handler"))
        with bounded_teardown(0.2, 0.4):
            time.sleep(0.05)
        time.sleep(1.0)                            # past both deadlines
        assert signal.getsignal(signal.SIGALRM) is not signal.SIG_DFL
        print("exited normally")
    """)
    assert done.returncode == 0, done.stderr
    assert done.stdout == "exited normally\n" and "Timeout" not in done.stderr, (done.stdout, done.stderr)


@pytest.mark.wallclock
@pytest.mark.slow
def test_a_teardown_that_raises_disarms_both_deadlines():
    done, _ = _run("""
        import time
        try:
            with bounded_teardown(0.2, 0.4):
                raise RuntimeError("rcl said no")
        except RuntimeError:
            pass
        time.sleep(1.0)
        print("exited normally")
    """)
    assert done.returncode == 0 and done.stdout == "exited normally\n", (done.returncode, done.stderr)


@pytest.mark.parametrize("dump_after, limit", [(0.0, 1.0), (1.0, 1.0), (2.0, 1.0)])
def test_the_dump_comes_before_the_limit(dump_after, limit):
    with pytest.raises(ValueError, match="dump_after < limit"):
        with bounded_teardown(dump_after, limit):
            pass
