"""A study (not a test): what a transient delay does to the paper's law, in process.

    .venv/bin/python tools/transient_delay.py [START_SAMPLE]

The paper experiment (neural, 4 s) with every command from START (400) on acting `lag`
samples late over a window: the arm gets the command of lag samples before, as when the
commands arrive late for a while. Prints, per window and lag, the largest tracking error after
START, the saturated samples and how long after the window the error is back under 0.5 mrad
(docs/delay.md, "Limits").
"""
from __future__ import annotations

import math
import sys

import numpy as np

from neural_block_control.core.references import PreviewWindow
from neural_block_control.params import factory
from neural_block_control.params.experiment import compose, controller_node

DURATION_S = 4.0
RECOVERED_RAD = 0.5e-3


def run_late(late: set[int], lag: int, duration: float = DURATION_S) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """|tracking error|, saturated flags and the applied torque per sample, (N, joints), when
    over the samples in `late` the command of `lag` samples before acts."""
    exp = compose("paper", "neural", overrides=[f"plant_sim.duration={duration}"])
    _, plant = factory.plant(exp.plant)
    T, N, joints = exp.sample_time, exp.steps, exp.joints
    measured_velocity = bool(exp.plant["publish_velocity"])
    refs = [factory.reference(exp.references[j]) for j in joints]
    controllers = [factory.joint_controller(exp.controllers[j], controller_node(j)) for j in joints]
    q0 = plant.measured_position()
    for i, c in enumerate(controllers):
        c.reset(float(q0[i]), float(plant.dq[i]) if measured_velocity else math.nan)
    windows = [PreviewWindow(r, T, c.preview_points) for c, r in zip(controllers, refs)]
    applied = [0.0] * len(joints)
    history: list[list[float]] = []
    error, saturated, torque = [], [], []
    for k in range(N):
        q, dq = plant.measured()
        tau, flags = [], []
        for i, c in enumerate(controllers):
            command = c.step(q[i], dq[i] if measured_velocity else math.nan, windows[i](k), applied[i], k)
            tau.append(command.effort)
            flags.append(command.saturated)
        history.append(tau)
        acting = history[max(0, k - lag)] if k in late else tau
        error.append([windows[i](k)[0] - q[i] for i in range(len(joints))])
        saturated.append(flags)
        torque.append(acting)
        applied = plant.step(acting).tolist()
    return np.abs(np.array(error)), np.array(saturated), np.array(torque)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    start = int(argv[0]) if argv else 400
    print(f"the paper experiment, neural, {DURATION_S} s; commands act `lag` samples late from sample {start}")
    for width in (20, 40, 100, 400):
        for lag in (1, 2, 3):
            error, saturated, torque = run_late(set(range(start, start + width)), lag)
            end = start + width
            bad = np.flatnonzero((error[end:] > RECOVERED_RAD).any(axis=1))
            recovered = (bad[-1] + 1) * 0.0025 if bad.size else 0.0
            print(f"  {width * 2.5:5.0f} ms, {lag} late: max |e| {np.round(1e3 * error[start:].max(axis=0), 3)} mrad, "
                  f"saturated {saturated.sum(axis=0)} samples, max |tau| {np.round(np.abs(torque[start:]).max(axis=0), 1)} N m, "
                  f"under {RECOVERED_RAD * 1e3} mrad {recovered:.2f} s after the window")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
