"""The soak (`make soak`; not part of `make test`): long `nbc run`s of the paper experiment,
30 min of simulated time in lockstep and 5 min in realtime by default, each watched from
outside while it runs.

Checks, per run:
- resident memory flat: per process (the runner, the supervisor, every node), the median
  RSS of the run's last tenth against the median of its second tenth (the first is start
  up) grows by at most RSS_GROWTH;
- latency not growing: state-to-command latency (step timing), p50 and p99 per window of
  wall time; the median p50 of the last quarter of the windows is at most LATENCY_GROWTH
  times that of the first quarter, plus LATENCY_SLACK_S;
- nothing lost: every sample in the record (steps as asked, no step-timing row missing)
  and, in lockstep, no message of the run missing; in realtime lost best-effort states and
  late commands are reported.

Writes OUT/soak.json (figures, verdicts, and the RSS and latency series over time) and
OUT/soak.png (RSS and latency over time, per process); exit status 1 when a check fails. docs/benchmarks.md ("Soak") has the figures.

    python tools/soak.py --out results/soak [--lockstep 1800] [--realtime 300]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from neural_block_control.bag import reader
from neural_block_control.loop import codec
from neural_block_control.loop.topics import STEP_TIMING

ROOT = Path(__file__).resolve().parents[1]
SAMPLE_S = 1.0
RSS_GROWTH = 0.10
LATENCY_GROWTH = 1.25
LATENCY_SLACK_S = 50e-6
WINDOWS = 40


def children(pid: int) -> list[int]:
    out: list[int] = []
    try:
        for task in Path(f"/proc/{pid}/task").iterdir():
            out += [int(c) for c in (task / "children").read_text().split()]
    except OSError:
        pass
    return out


def process_name(pid: int) -> str:
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return ""
    for arg in argv:
        if arg.startswith(b"__node:="):
            return arg.split(b"=", 1)[1].decode()
    return "supervisor" if any(b"app.supervisor" in a for a in argv) else ""


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def watch(argv: list[str], out: Path) -> tuple[int, dict[str, list[tuple[float, float]]], float]:
    """Run nbc and sample each process's RSS every SAMPLE_S s while the plant runs."""
    out.mkdir(parents=True, exist_ok=True)
    log = open(out / "nbc.log", "wb")
    proc = subprocess.Popen([sys.executable, "-m", "neural_block_control", *argv], stdout=log,
                            stderr=subprocess.STDOUT, cwd=ROOT, start_new_session=True)
    rss: dict[str, list[tuple[float, float]]] = {}
    names: dict[int, str] = {}
    plant: int | None = None
    t0 = time.monotonic()
    while proc.poll() is None:
        now = time.monotonic() - t0
        pids = {proc.pid: "runner"}
        for child in children(proc.pid):
            if not names.get(child):  # not cached while empty: between fork and exec
                names[child] = process_name(child)
            if names[child]:
                pids[child] = names[child]
                if names[child] == "plant_sim":
                    plant = child
        if plant is not None and plant not in pids:
            time.sleep(SAMPLE_S)  # the run is over: what follows (reading the bag) is not watched
            continue
        for pid, name in pids.items():
            value = rss_mb(pid)
            if value is not None:
                rss.setdefault(name, []).append((now, value))
        time.sleep(SAMPLE_S)
    log.close()
    return proc.returncode, rss, time.monotonic() - t0


def rss_check(samples: list[tuple[float, float]]) -> dict[str, Any]:
    values = np.array([v for _, v in samples])
    n = values.size
    if n < 20:
        return {"samples": int(n), "ok": True, "note": "too short to judge"}
    early = float(np.median(values[n // 10: n // 5]))
    late = float(np.median(values[-(n // 10):]))
    growth = late / early - 1.0
    return {"samples": int(n), "rss_early_mb": early, "rss_late_mb": late, "rss_max_mb": float(values.max()),
            "growth": growth, "ok": growth <= RSS_GROWTH}


def step_timing(bag: Path, joints: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """wall time (s), pooled latency per sample (NaN when late), late count per sample."""
    decode = codec.JointStateDecoder()
    wall, latency, late = [], [], []
    for msg in reader.iter_messages(bag, topics=[STEP_TIMING], log_time_order=False):
        js = decode(msg.data)
        row = dict(zip(js.name, js.position))
        wall.append(row.get("wall_time_s", np.nan))
        latency.append([row.get(f"{j}_latency_s", np.nan) for j in joints])
        late.append(row.get("late_or_missing", np.nan))
    return np.array(wall), np.array(latency), np.array(late)


def _percentiles(wall: np.ndarray, latency: np.ndarray, edges: np.ndarray) -> tuple[list, list, list]:
    which = np.clip(np.searchsorted(edges, wall, side="right") - 1, 0, WINDOWS - 1)
    t, p50, p99 = [], [], []
    for w in range(WINDOWS):
        values = latency[which == w].ravel()
        values = values[np.isfinite(values)]
        if values.size:
            t.append(float(0.5 * (edges[w] + edges[w + 1])))
            p50.append(float(np.percentile(values, 50)))
            p99.append(float(np.percentile(values, 99)))
    return t, p50, p99


def latency_windows(wall: np.ndarray, latency: np.ndarray, joints: list[str]) -> dict[str, Any]:
    """p50 and p99 per window of wall time, pooled (the check) and per joint (its
    controller process)."""
    edges = np.linspace(np.nanmin(wall), np.nanmax(wall), WINDOWS + 1)
    t, p50, p99 = _percentiles(wall, latency, edges)
    quarter = max(1, len(p50) // 4)
    first, last = float(np.median(p50[:quarter])), float(np.median(p50[-quarter:]))
    first99, last99 = float(np.median(p99[:quarter])), float(np.median(p99[-quarter:]))
    per_joint = {}
    for i, joint in enumerate(joints):
        jt, j50, j99 = _percentiles(wall, latency[:, i], edges)
        per_joint[f"{joint}_controller"] = {"time_s": jt, "p50_s": j50, "p99_s": j99}
    return {"time_s": t, "p50_s": p50, "p99_s": p99, "p50_first_quarter_s": first, "p50_last_quarter_s": last,
            "p99_first_quarter_s": first99, "p99_last_quarter_s": last99, "per_process": per_joint,
            "ok": last <= LATENCY_GROWTH * first + LATENCY_SLACK_S}


def phase(mode: str, duration: float, out: Path, extra: list[str]) -> dict[str, Any]:
    print(f"soak: {mode}, {duration:g} s simulated, into {out}", flush=True)
    argv = ["run", "--experiment", "paper", "--controller", "neural", "--mode", mode, "--duration", str(duration),
            "--out", str(out), "--quiet", *extra]
    code, rss, wall = watch(argv, out)
    result: dict[str, Any] = {"mode": mode, "duration_s": duration, "exit_code": code, "wall_s": wall}
    metrics_path = out / "metrics.json"
    if not metrics_path.exists():
        result["ok"] = False
        return result
    metrics = json.loads(metrics_path.read_text())
    expected = int(round(duration / metrics["sample_time_s"]))
    missing = metrics.get("missing_messages", {})
    lost = {"steps": metrics["steps"], "expected_steps": expected, "missing_messages": missing,
            "late_or_missing_commands": metrics["timing"]["late_or_missing_commands"],
            "fresh_command_fraction": metrics["timing"]["fresh_command_fraction"]}
    lost["ok"] = (code == 0 and metrics["steps"] == expected and not missing.get("step_timing")
                  and (mode == "realtime" or not any(missing.values())))
    wall_t, latency, _ = step_timing(out / "bag", list(metrics["joints"]))
    result.update({
        "rms_tracking_error_rad": {j: m["rms_tracking_error_rad"] for j, m in metrics["joints"].items()},
        "lost": lost, "latency": latency_windows(wall_t, latency, list(metrics["joints"])),
        "rss": {name: rss_check(samples) for name, samples in rss.items()},
        "rss_samples": {name: [(round(t, 2), round(v, 2)) for t, v in samples] for name, samples in rss.items()},
        "cpu_s": {n: p.get("cpu_s") for n, p in metrics.get("processes", {}).items()},
    })
    result["ok"] = lost["ok"] and result["latency"]["ok"] and all(r["ok"] for r in result["rss"].values())
    return result


def figure(results: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(results), figsize=(6.0 * len(results), 6.5), squeeze=False)
    for c, result in enumerate(results):
        ax = axes[0, c]
        for name, samples in sorted(result.get("rss_samples", {}).items()):
            t, v = zip(*samples)
            ax.plot(np.array(t) / 60.0, v, label=name)
        ax.set(title=f"{result['mode']}, {result['duration_s'] / 60:g} min simulated: resident memory",
               xlabel="wall time (min)", ylabel="RSS (MB)")
        ax.legend(fontsize=7, loc="center right")
        ax = axes[1, c]
        latency = result.get("latency", {})
        for (name, curves), color in zip(sorted(latency.get("per_process", {}).items()), ("tab:blue", "tab:red")):
            t = np.array(curves["time_s"]) / 60.0
            ax.plot(t, np.array(curves["p50_s"]) * 1e3, "-", color=color, label=f"{name} p50")
            ax.plot(t, np.array(curves["p99_s"]) * 1e3, ":", color=color, label=f"{name} p99")
        ax.set(title="state-to-command latency per window, per controller", ylabel="latency (ms)",
               xlabel="wall time of the plant (min)", yscale="log")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "soak")
    parser.add_argument("--lockstep", type=float, default=1800.0, help="simulated s in lockstep (0: skip)")
    parser.add_argument("--realtime", type=float, default=300.0, help="simulated s in realtime (0: skip)")
    args = parser.parse_args()
    results = []
    for mode, duration in (("lockstep", args.lockstep), ("realtime", args.realtime)):
        if duration > 0:
            results.append(phase(mode, duration, args.out / mode, []))
    document = {"machine": f"{platform.machine()}, {os.cpu_count()} cores, load average "
                           f"{os.getloadavg()[0]:.2f} at the end", "started_by": "tools/soak.py",
                "criteria": {"rss_growth_max": RSS_GROWTH, "latency_growth_max": LATENCY_GROWTH,
                             "latency_slack_s": LATENCY_SLACK_S},
                "runs": results,
                "ok": all(r["ok"] for r in results)}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "soak.json").write_text(json.dumps(document, indent=2) + "\n")
    figure(results, args.out / "soak.png")
    for r in results:
        rss = ", ".join(f"{n} {v.get('rss_late_mb', float('nan')):.0f} MB ({100 * v.get('growth', 0):+.1f} %)"
                        for n, v in r.get("rss", {}).items())
        lat = r.get("latency", {})
        print(f"soak {r['mode']}: {'ok' if r['ok'] else 'FAILED'}; exit {r['exit_code']}, {r['wall_s']:.0f} s wall; "
              f"lost {r.get('lost')}; latency p50 {1e3 * lat.get('p50_first_quarter_s', float('nan')):.3f} -> "
              f"{1e3 * lat.get('p50_last_quarter_s', float('nan')):.3f} ms; RSS {rss}")
    print(f"wrote {args.out / 'soak.json'} and {args.out / 'soak.png'}")
    return 0 if document["ok"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
