"""The soft E-stop on the paper's brakeless arm: stop category 0 (zero torque at once, the
schema's default) against 1 (`safety.estop_damping`, the arm's overlay: damped, then zero
torque once still).

    .venv/bin/python tools/estop_fall.py

The arm is held at q = (0.8, 0.6) rad by gravity compensation and a PD through the bridges'
plant side (loop/bridge.py BridgeCore over the simulated arm, lockstep), and the E-stop is
engaged 1 s in; the figures are over the 3 s after it (docs/hardware_bridge.md, "Safety
layer")."""
from __future__ import annotations

import dataclasses

import numpy as np

from neural_block_control.loop.bridge import BridgeCore
from neural_block_control.params import factory
from neural_block_control.params.experiment import compose
from sim_plant.model import ArmModel

HOLD = np.array([0.8, 0.6])      # rad
KP, KD = np.array([200.0, 20.0]), np.array([20.0, 2.0])
ESTOP_AT, AFTER = 400, 1200      # samples


def run(estop_damping: bool) -> str:
    robot, backend, safety = factory.simulated_bridge(compose("paper", "neural").plant)
    model = ArmModel.from_robot(robot)
    core = BridgeCore(backend, dataclasses.replace(safety, estop_damping=estop_damping), realtime=False)
    sample = core.start(arm=True)
    peak, q_at, stopped = np.zeros(2), None, None
    for k in range(ESTOP_AT + AFTER):
        q, dq = np.array(sample.q), np.array(sample.dq)
        if k == ESTOP_AT:
            q_at = q
            core.emergency_stop(True, core.gate.instant())
        tau = model.gravity(q) + KP * (HOLD - q) - KD * dq
        for i, joint in enumerate(core.joints):   # refused once the E-stop is engaged
            core.on_decoded(i, k * core.gate.t_ns, (joint,), (float(tau[i]),), 0.0)
        sample = core.advance().sample
        if k >= ESTOP_AT:
            peak = np.maximum(peak, np.abs(sample.dq))
            if stopped is None and core.safety.state != "damping":
                stopped = k + 1 - ESTOP_AT
    T = core.gate.sample_time
    return (f"estop_damping {str(estop_damping).lower():5}: q {q_at.round(3)} rad at the E-stop, "
            f"{np.array(sample.q).round(3)} rad 3 s after; peak |dq| {peak.round(2)} rad/s; "
            f"{core.safety.state} ({'at once' if stopped in (None, 1) else f'from {stopped * T:.2f} s'})")


if __name__ == "__main__":
    for damped in (False, True):
        print(run(damped))
