"""The CPU a run's processes take per sample (app/cpu.py), read from /proc as `nbc run` does."""
from __future__ import annotations

import os
import time

import pytest

from neural_block_control.app.cpu import CpuMeter, cpu_seconds, describe


def _burn(seconds: float) -> None:
    end = time.process_time() + seconds
    while time.process_time() < end:
        pass


def test_the_meter_gives_cpu_per_sample_from_the_first_sample_on():
    """Readings before the first sample do not count; the figure is the CPU between the first
    and the last reading over the samples between them; a process read over too few samples
    gives none."""
    meter = CpuMeter()
    me = {"this": os.getpid()}
    meter.read(me, 0, now=0.0)            # before the first sample: start-up, not counted
    _burn(0.03)
    meter.read({**me, "brief": os.getpid()}, 1, now=0.0)
    start = cpu_seconds(os.getpid())
    _burn(0.1)
    meter.read({**me, "brief": os.getpid()}, 201, now=0.05)   # "brief": read over 0.05 s only
    meter.read(me, 201, now=1.0)
    spent = cpu_seconds(os.getpid()) - start
    meter.read({"short": os.getpid()}, 205, now=1.0)          # 4 samples: too few for a figure
    meter.read({"short": os.getpid()}, 209, now=3.0)
    per = meter.per_sample()
    assert set(per) == {"this"}
    assert per["this"] == pytest.approx(spent / 200, abs=0.02 / 200)   # /proc counts 10 ms ticks
    assert 0.07 / 200 < per["this"] < 0.3 / 200
    summary = meter.summary(0.0025, cores=2)
    assert summary == {"per_sample_s": per["this"], "cores": 2, "load": per["this"] / (0.0025 * 2)}


def test_a_process_that_ended_keeps_its_last_reading():
    meter = CpuMeter()
    meter.read({"plant": os.getpid(), "other": os.getpid()}, 1, own=1.0, now=0.0)
    meter.read({"other": os.getpid()}, 100, own=1.5, now=1.0)   # the plant has exited
    meter.read({"other": os.getpid()}, 200, own=2.0, now=2.0)
    assert meter.last["plant"][0] == 1 and meter.last["other"][0] == 200
    assert meter.per_sample()["nbc run"] == pytest.approx(1.0 / 199)
    assert cpu_seconds(2 ** 22 + 12345) is None   # no such process


@pytest.mark.parametrize("mode, load, wall, says, warns", [
    ("realtime", 0.35, None, "35 % of 2 cores at real time", False),
    ("realtime", 0.86, None, "86 % of 2 cores at real time; more than realtime can sustain", True),
    ("lockstep", 0.95, 0.0025 / 0.9, "95 % of 2 cores at real time, 86 % while this run went at 0.9x: bound by CPU", True),
    ("lockstep", 0.44, 0.0025 / 1.9, "44 % of 2 cores at real time, 84 % while this run went at 1.9x: bound by CPU", True),
    ("lockstep", 0.2, 0.0025 / 1.0, "20 % of 2 cores at real time, 20 % while this run went at 1x", False),
])
def test_the_line_says_whether_the_host_has_headroom(mode, load, wall, says, warns):
    cpu = {"per_sample_s": load * 0.0025 * 2, "cores": 2, "load": load}
    line = describe(cpu, 0.0025, mode, wall)
    assert says in line, line
    assert ("sustain" in line or "bound by CPU" in line) == warns
