"""How much each joint's torque swings from sample to sample, in healthy runs and in a loop
that oscillates: the figures behind the chatter guard's variation rule (loop/safety.py,
ChatterWatch; docs/hardware_bridge.md, "Safety layer").

    .venv/bin/python tools/torque_variation.py [--window 40] [--duration 20]

For each run (in one process, app/simulate.py: the bridges' own plant side and safety layer)
it prints, per joint, the largest total variation of the torque in force over any `window`
consecutive samples, sum |tau(k) - tau(k-1)|, in units of the joint's effort limit, and
what the safety layer did. A torque that goes one way within its limits varies by at most 2
limits over any window; the sweep covers the shipped arms, controllers and scenarios, and
gains made for a delay on a loop without one (which the rule is for)."""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from neural_block_control.app.simulate import run_in_process
from neural_block_control.app.tune import TuneOptions, tune
from neural_block_control.params.experiment import compose

#: (label, experiment, controller, plant, scenarios, overrides); an arm without controller
#: sections gets gains derived from its model (docs/robots.md)
RUNS: list[tuple[str, str, str, str | None, list[str], list[str]]] = [
    *[(f"ITL {c} {s}", "paper", c, None, [s], [])
      for c in ("neural", "pid", "computed_torque", "neural_bias")
      for s in ("nominal", "payload_1kg", "payload_2kg", "friction_x2", "quantized", "excitation")],
    ("ITL neural_delay at 2.5 ms", "paper", "neural_delay", None, ["quantized"], ["plant_sim.actuation_delay=0.0025"]),
    ("ITL pid_delay at 2.5 ms", "paper", "pid_delay", None, ["quantized"], ["plant_sim.actuation_delay=0.0025"]),
    ("ITL neural, one sample late", "paper", "neural", None, ["delay_one_sample"], []),
    *[(f"{arm} {c} {s}", "paper", c, arm, [s], [])
      for c in ("neural", "pid")
      for arm in ("ur5", "panda", "double_pendulum", "itl_2dof_urdf") for s in ("nominal", "quantized", "excitation")],
]


def variation(effort: np.ndarray, limits: np.ndarray, window: int) -> np.ndarray:
    """Per joint: the largest sum of |tau(k) - tau(k-1)| over `window` consecutive steps, in
    effort limits (the steps of samples with no torque in force, NaN, count as none)."""
    steps = np.nan_to_num(np.abs(np.diff(effort, axis=0)))
    if len(steps) < window:
        return steps.sum(axis=0) / limits
    total = np.cumsum(np.vstack([np.zeros((1, steps.shape[1])), steps]), axis=0)
    return np.max(total[window:] - total[:-window], axis=0) / limits


def one(label: str, experiment: str, controller: str, plant: str | None, scenarios: list[str],
        overrides: list[str], duration: float, window: int) -> None:
    exp = compose(experiment, controller, plant=plant, scenarios=scenarios,
                  overrides=[f"plant_sim.duration={duration}", *overrides])
    log, metrics = run_in_process(exp)
    limits = np.array([metrics["joints"][j]["effort_limit_nm"] for j in exp.joints])
    tv = variation(np.asarray(log.effort, dtype=float), limits, window)
    safety = metrics.get("safety") or {}
    exit_ = next((e for e in safety.get("events", []) if e.startswith("safety: active -> ")), "")
    what = (f"left active at {safety['left_active_at_s']:.2f} s: {exit_.split(': ', 2)[-1][:100]}"
            if safety.get("left_active_at_s") is not None else "active to the end")
    print(f"{label:44s} largest {tv.max():6.3f} ({exp.joints[int(tv.argmax())]}); {what}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--window", type=int, default=40, help="samples (40: 0.1 s at 400 Hz)")
    parser.add_argument("--duration", type=float, default=20.0, help="s of each run")
    args = parser.parse_args()
    for run in RUNS:
        one(*run, duration=args.duration, window=args.window)
    # gains made for a delay, on a loop without it (docs/robots.md, "Gains for a delay")
    with tempfile.TemporaryDirectory() as tmp:
        for arm, delay in (("ur5", 0.0017), ("ur5", 0.0025), ("panda", 0.0025), ("double_pendulum", 0.0025)):
            out = Path(tmp) / f"{arm}_{delay}"
            tune(TuneOptions(plant=arm, out=out, expected_delay=delay, check=False), None)
            for actual in (0.0, delay):
                one(f"{arm} gains for {1e3 * delay:.1f} ms at {1e3 * actual:.1f} ms", "paper",
                    str(out / "neural.yaml"), arm, ["nominal"], [f"plant_sim.actuation_delay={actual}"],
                    args.duration, args.window)


if __name__ == "__main__":
    main()
