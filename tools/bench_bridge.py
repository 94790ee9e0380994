"""Benchmark (not a test): realtime runs of the paper's experiment over ROS 2 with the arm that
never waits, against the same experiment in lockstep (= `nbc simulate`, bit for bit).

    .venv/bin/python tools/bench_bridge.py --out results/bench_bridge [--runs 400:20 400:60 1000:20 1000:60]

Each run is `nbc run --mode realtime --controller neural` at the sample rate (Hz) and
duration (s) given; the figures: fresh-command fraction, latency (state published to
command received) and the delay the physics sees (sample instant to the command's arrival,
from /plant_sim/step_timing's `<joint>_arrival_s`; it acts actuation_delay later), RMS
tracking error per joint against lockstep's, and the plant's overruns. Prints a Markdown
table with the machine and its load."""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np

from neural_block_control.app.simulate import run_in_process
from neural_block_control.bag import reader
from neural_block_control.loop import codec as wire
from neural_block_control.params.experiment import compose


def arrivals(bag: Path, joints: list[str]) -> np.ndarray:
    """Every fresh command's arrival after its sample instant (s), all joints pooled."""
    out = []
    for msg in reader.iter_messages(bag, topics=["/plant_sim/step_timing"], log_time_order=False):
        _, names, values, _, _ = wire.decode_joint_state(msg.data)
        row = dict(zip(names, values))
        out += [row[f"{j}_arrival_s"] for j in joints if np.isfinite(row.get(f"{j}_arrival_s", np.nan))]
    return np.array(out)


def plant_counts(log: Path) -> dict[str, int]:
    line = next((line for line in log.read_text().splitlines() if "plant_sim: steps " in line), "")
    body = line.split("plant_sim: ", 1)[-1].split(";")[0]
    return {k: int(v) for k, v in (item.rsplit(" ", 1) for item in body.split(", ") if " " in item)}


def one(rate: int, duration: float, out: Path, extra: list[str]) -> dict:
    T = 1.0 / rate
    sets = [f"/**.sample_time={T!r}", *extra]
    run_dir = out / f"rt_{rate}hz_{int(duration)}s"
    index = 1
    while run_dir.exists():  # one folder per run: a repeated spec gets its own
        index += 1
        run_dir = out / f"rt_{rate}hz_{int(duration)}s_{index}"
    cmd = [sys.executable, "-m", "neural_block_control", "run", "--mode", "realtime", "--controller", "neural",
           "--duration", str(duration), "--out", str(run_dir), "--quiet"]
    for s in sets:
        cmd += ["--set", s]
    # a run that loses recorded messages (a loaded machine) still writes its metrics.json
    code = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    metrics = json.loads((run_dir / "metrics.json").read_text())
    exp = compose("paper", "neural", overrides=[*sets, f"plant_sim.duration={duration!r}"])
    _, lockstep = run_in_process(exp)
    a = arrivals(run_dir / "bag", exp.joints)
    counts = plant_counts(run_dir / "logs" / "plant_sim.log")
    return {"rate": rate, "duration": duration, "timing": metrics["timing"],
            "arrival_p50": float(np.percentile(a, 50)), "arrival_p99": float(np.percentile(a, 99)),
            "overruns": counts.get("overruns", 0), "skipped": counts.get("skipped_states", 0),
            "watchdog": counts.get("watchdog", 0), "exit": code.returncode,
            "failure": code.stderr.strip().splitlines()[0] if code.returncode else "",
            "rms": {j: (metrics["joints"][j]["rms_tracking_error_rad"], lockstep["joints"][j]["rms_tracking_error_rad"])
                    for j in exp.joints}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("results/bench_bridge"))
    parser.add_argument("--runs", nargs="*", default=["400:20", "400:60", "1000:20", "1000:60"])
    parser.add_argument("--set", action="append", default=[], help="more --set of every run")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"load average before {os.getloadavg()[0]:.1f}")
    print("| run | fresh | latency p50 / p99 (ms) | instant to arrival p50 / p99 (ms) | overruns (skipped) "
          "| RMS shoulder rt / lockstep (mrad) | RMS elbow rt / lockstep (mrad) |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    results = []
    for spec in args.runs:
        rate, duration = spec.split(":")
        r = one(int(rate), float(duration), args.out, args.set)
        results.append(r)
        t = r["timing"]
        cells = [f"{rate} Hz, {duration} s", f"{100 * t['fresh_command_fraction']:.3f} %",
                 f"{1e3 * t['latency_p50_s']:.3f} / {1e3 * t['latency_p99_s']:.3f}",
                 f"{1e3 * r['arrival_p50']:.3f} / {1e3 * r['arrival_p99']:.3f}",
                 f"{r['overruns']} ({r['skipped']})" + (", watchdog" if r["watchdog"] else "")]
        for rt, ls in r["rms"].values():
            cells.append(f"{1e3 * rt:.4f} / {1e3 * ls:.4f} ({100 * (rt / ls - 1):+.0f} %)")
        print("| " + " | ".join(cells) + " |" + (f" ({r['failure']})" if r["failure"] else ""), flush=True)
    print(f"load average after {os.getloadavg()[0]:.1f}")
    (args.out / "bench_bridge.json").write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
