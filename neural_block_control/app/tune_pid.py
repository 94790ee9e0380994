"""The PID baseline's gains by its tuning rule for an actuation delay (docs/delay.md, "A PID
that is fair under delay"): (s + wn)^3 on each joint's J = M_ii at q2 = pi/2 (the rule of
config/controllers/pid.yaml), one wn for all joints, the largest for which the coupled sampled
loop keeps a 6 dB gain margin (params/tuning.py) at every posture the experiment's references
visit, with each command acting `delay` after its sample instant.

    .venv/bin/python tools/tune_pid.py --delay 0.0025 > config/controllers/pid_delay.yaml
"""
from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from neural_block_control.params import factory, tuning
from neural_block_control.params.experiment import Experiment, compose, controller_node
from sim_plant.model import ArmModel


@dataclass(frozen=True)
class RetunedPID:
    delay: float
    wn: float
    inertias: list[float]
    q2_range: tuple[float, float]
    params: dict[str, dict[str, Any]]   # joint -> its controller's parameters


def retune(exp: Experiment, delay: float) -> RetunedPID:
    """The rule's gains for `exp`'s arm and references under `delay` (wn to 0.1 rad/s, down)."""
    T = exp.sample_time
    robot = factory.robot(exp.plant)
    model = ArmModel.from_robot(robot)
    refs = [factory.reference(exp.references[j]) for j in exp.joints]
    postures = tuning.workspace(refs, float(exp.plant["duration"]) or 20.0)
    masses = [model.mass_matrix(q) for q in postures]
    middle = [0.0] + [math.pi / 2] * (len(exp.joints) - 1)
    inertias = np.diag(model.mass_matrix(middle)).copy()
    wn = float(tuning.largest_wn(masses, inertias, T, per_joint=False, delay=delay)[0])
    wn = math.floor(wn * 10.0) / 10.0
    params = {}
    for joint, J, spec in zip(exp.joints, inertias, robot.joints):
        est = tuning.JointEstimate(joint=joint, sample_time=T, input_gain=(T / J,) * 3, inertia=float(J),
                                   effort_limit=spec.effort_limit)
        params[joint] = tuning.pid(est, wn)
    q2 = postures[:, 1] if postures.shape[1] > 1 else postures[:, 0]
    return RetunedPID(delay, wn, [float(J) for J in inertias], (float(q2.min()), float(q2.max())), params)


def overrides(pid: RetunedPID) -> list[str]:
    """`--set` entries that give the PID controllers these gains."""
    return [f"{controller_node(joint)}.pid.{key}={value!r}"
            for joint, p in pid.params.items() for key, value in p["pid"].items()]


def controller_file(exp: Experiment, pid: RetunedPID, digits: int = 6) -> str:
    """A config/controllers file of these gains, with how they were derived."""
    d = pid.delay
    lines = [
        f"# Decentralized PID retuned for an actuation delay of {d * 1e3:g} ms (command k acts from",
        f"# k T + {d:g} s, the previous torque until then), by the rule of config/controllers/pid.yaml",
        "# with the delay in its loop model (docs/delay.md, \"A PID that is fair under delay\"):",
        f"# - (s + wn)^3 on J = M_ii at q2 = pi/2 ({', '.join(f'{J:.4f}' for J in pid.inertias)} kg m^2):",
        "#   kp = 3 J wn^2, ki = J wn^3, kd = 3 J wn; derivative filter T/5; anti-windup sqrt(3)/wn;",
        f"# - wn = {pid.wn:g} rad/s: the largest for which the coupled sampled loop, the delay in it,",
        f"#   keeps a 6 dB gain margin over q2 in [{pid.q2_range[0]:.2f}, {pid.q2_range[1]:.2f}] rad "
        f"(T = {exp.sample_time:g} s;",
        f"#   69 rad/s without the delay). Written by tools/tune_pid.py --delay {d:g}.",
    ]
    for joint, p in pid.params.items():
        g = p["pid"]
        lines += [f"{controller_node(joint)}:", "  ros__parameters:", f"    joint: {joint}",
                  "    controller_type: pid", f"    tau_max: {p['tau_max']:g}",
                  f"    pid: {{kp: {g['kp']:.{digits}g}, ki: {g['ki']:.{digits}g}, kd: {g['kd']:.{digits}g}, "
                  f"derivative_filter: {g['derivative_filter']:g}, "
                  f"antiwindup_time: {g['antiwindup_time']:.{digits - 2}g}}}"]
    return "\n".join(lines) + "\n" + (delay_section(d) if d > 0.0 else "")


def delay_section(delay: float) -> str:
    """The `nbc` section of a controller file whose gains are made for `delay`: an arm whose
    joints the file has no sections for gets gains derived for it (params/experiment.py)."""
    return ("\n# what the gains are made for: an arm whose joints this file has no sections for gets gains\n"
            "# derived for the same delay (docs/robots.md, \"Gains for a delay\")\n"
            f"nbc:\n  ros__parameters:\n    tuned_for_delay: {delay!r}\n")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--experiment", default="paper")
    parser.add_argument("--delay", type=float, default=0.0, help="actuation delay in the loop model (s)")
    args = parser.parse_args(argv)
    exp = compose(args.experiment, "pid")
    print(controller_file(exp, retune(exp, args.delay)), end="")
    return 0
