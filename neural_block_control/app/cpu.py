"""How much CPU a run over ROS takes per sample, process by process, against the host's cores.

Whether a loop can keep its period on a machine is a question of CPU before anything else: a
loop whose processes need more than the cores give falls behind in lockstep (slower than real
time) and, in realtime, starves its lowest-priority nodes first and then misses its deadlines
(docs/ros_interface.md, "Realtime timing"). `nbc run` measures it from /proc while the run
goes on, from the first sample the monitor sees (the processes' start-up excluded) to the
last, and prints it under the metrics table.
"""
from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any, Mapping

#: a run whose processes take more than this share of the cores has no headroom for realtime
REALTIME_HEADROOM = 0.8
#: samples and wall time between the first and the last reading below which no figure is
#: given: two readings of the runner's polls (0.1 s apart). /proc counts CPU in 10 ms ticks,
#: so a run under a second gives coarse figures (a second gives a process's share to 1 %)
MIN_SAMPLES = 10
MIN_SPAN_S = 0.1


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU time of a running process (Linux /proc), None when unknown."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


class CpuMeter:
    """Each process's CPU time at the first sample the run reached and at the latest reading
    while it still ran (a process that ends by itself, as the plant does, keeps its last)."""

    def __init__(self) -> None:
        self.first: dict[str, tuple[int, float, float]] = {}   # name -> (sample, CPU s, wall s)
        self.last: dict[str, tuple[int, float, float]] = {}

    def read(self, running: Mapping[str, int], sample: int, own: float | None = None,
             now: float | None = None) -> None:
        """Readings of the processes still running (name -> pid) at `sample`, the samples
        done so far (none before the first; the caller stops reading once the run's last is
        done: what comes after, the flush and the teardown, is no sample's); `own`: the CPU
        time of the reading process itself (the runner's monitor), counted as `nbc run`;
        `now`: the monotonic time of the reading."""
        if sample <= 0:
            return
        now = time.monotonic() if now is None else now
        readings: dict[str, float | None] = {name: cpu_seconds(pid) for name, pid in running.items()}
        if own is not None:
            readings["nbc run"] = own
        for name, value in readings.items():
            if value is None:
                continue
            self.first.setdefault(name, (sample, value, now))
            self.last[name] = (sample, value, now)

    def per_sample(self) -> dict[str, float]:
        """CPU seconds per sample of every process read over at least MIN_SAMPLES samples
        and MIN_SPAN_S seconds."""
        out = {}
        for name, (k0, c0, t0) in self.first.items():
            k1, c1, t1 = self.last[name]
            if k1 - k0 >= MIN_SAMPLES and t1 - t0 >= MIN_SPAN_S:
                out[name] = (c1 - c0) / (k1 - k0)
        return out

    def summary(self, sample_time: float, cores: int | None = None) -> dict[str, Any] | None:
        """metrics.json's `cpu`: the run's processes together per sample, the cores, and the
        share of them the run took (1.0: every core busy all the time); None without
        readings."""
        per = self.per_sample()
        if not per:
            return None
        cores = cores or os.cpu_count() or 1
        total = sum(per.values())
        return {"per_sample_s": total, "cores": cores, "load": total / (sample_time * cores)}


def describe(cpu: dict[str, Any], sample_time: float, mode: str, wall_per_sample: float | None = None) -> str:
    """The line every `nbc run` prints: the CPU per sample against the cores at real time
    (what realtime asks of the host) and, for a lockstep run, while it ran; in realtime,
    whether that leaves headroom."""
    line = (f"CPU: the run's processes took {1e3 * cpu['per_sample_s']:.2f} ms per "
            f"{1e3 * sample_time:g} ms sample: {100 * cpu['load']:.0f} % of {cpu['cores']} cores at real time")
    if mode == "realtime" and cpu["load"] > REALTIME_HEADROOM:
        line += ("; more than realtime can sustain on this host (expect late commands and the "
                 "watchdog: docs/ros_interface.md, \"Realtime timing\")")
    elif mode == "lockstep" and wall_per_sample:
        busy = cpu["per_sample_s"] / (wall_per_sample * cpu["cores"])
        line += f", {100 * busy:.0f} % while this run went at {sample_time / wall_per_sample:.2g}x"
        if busy > REALTIME_HEADROOM:
            line += ": bound by CPU"
    return line
