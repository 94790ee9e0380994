"""The PID baseline's gains by its tuning rule, for an actuation delay (docs/delay.md, "A PID
that is fair under delay"): (s + wn)^3 on each joint's J = M_ii at q2 = pi/2, wn the largest
for which the coupled sampled loop with every gain doubled stays stable at every configuration
the experiment's references visit, with command k acting from k T + delay.

    .venv/bin/python tools/tune_pid.py --delay 0.0025 > config/controllers/pid_delay.yaml
"""
from __future__ import annotations

import argparse
import math
from dataclasses import dataclass

import numpy as np

from neural_block_control.core.pid_tuning import PIDTuning, largest_wn, pole_placement
from neural_block_control.params import factory
from neural_block_control.params.experiment import Experiment, compose, controller_node
from sim_plant.model import ArmModel


@dataclass(frozen=True)
class RetunedPID:
    delay: float
    wn: float
    inertias: list[float]
    q2_range: tuple[float, float]
    gains: dict[str, PIDTuning]


def retune(exp: Experiment, delay: float, margin: float = 2.0, every: int = 20) -> RetunedPID:
    """The rule's gains for `exp`'s arm and references under `delay` (wn to 0.1 rad/s, down)."""
    T = exp.sample_time
    arm = factory.arm(exp.plant)
    model = ArmModel.from_params(arm)
    refs = [factory.reference(exp.references[j]) for j in exp.joints]
    configs = [[r.position(k * T) for r in refs] for k in range(0, exp.steps, every)]
    masses = [model.mass_matrix([0.0, *q[1:]]) for q in configs]  # M does not depend on q1
    middle = [0.0] + [math.pi / 2] * (len(arm.joints) - 1)
    inertias = [float(x) for x in np.diag(model.mass_matrix(middle))]
    wn = math.floor(largest_wn(masses, inertias, T, delay, margin) * 10.0) / 10.0
    gains = {j: pole_placement(J, wn, T) for j, J in zip(exp.joints, inertias)}
    q2 = [q[1] for q in configs]
    return RetunedPID(delay, wn, inertias, (min(q2), max(q2)), gains)


def overrides(pid: RetunedPID) -> list[str]:
    """`--set` entries that give the PID controllers these gains."""
    out = []
    for joint, g in pid.gains.items():
        node = controller_node(joint)
        out += [f"{node}.pid.kp={g.kp!r}", f"{node}.pid.ki={g.ki!r}", f"{node}.pid.kd={g.kd!r}",
                f"{node}.pid.derivative_filter={g.derivative_filter!r}",
                f"{node}.pid.antiwindup_time={g.antiwindup_time!r}"]
    return out


def controller_file(exp: Experiment, pid: RetunedPID, margin: float, digits: int = 6) -> str:
    """A config/controllers file of these gains, with how they were derived."""
    d = pid.delay
    lines = [
        f"# Decentralized PID retuned for an actuation delay of {d * 1e3:g} ms (command k acts from",
        f"# k T + {d:g} s, the previous torque until then), by the rule of config/controllers/pid.yaml",
        "# with the delay in its loop model (docs/delay.md, \"A PID that is fair under delay\"):",
        f"# - (s + wn)^3 on J = M_ii at q2 = pi/2 ({', '.join(f'{J:.4f}' for J in pid.inertias)} kg m^2):",
        "#   kp = 3 J wn^2, ki = J wn^3, kd = 3 J wn; derivative filter T/5; anti-windup sqrt(3)/wn;",
        f"# - wn = {pid.wn:g} rad/s: the largest for which the coupled two-joint sampled loop, the delay",
        f"#   in it, stays stable with every gain x{margin:g} over q2 in [{pid.q2_range[0]:.2f}, "
        f"{pid.q2_range[1]:.2f}] rad (T = {exp.sample_time:g} s;",
        f"#   wn = 69 rad/s without the delay). Written by tools/tune_pid.py --delay {d:g}.",
    ]
    arm = factory.arm(exp.plant)
    for (joint, g), link in zip(pid.gains.items(), arm.links):
        lines += [f"{controller_node(joint)}:", "  ros__parameters:", f"    joint: {joint}",
                  "    controller_type: pid", f"    tau_max: {link.effort_limit:g}",
                  f"    pid: {{kp: {g.kp:.{digits}g}, ki: {g.ki:.{digits}g}, kd: {g.kd:.{digits}g}, "
                  f"derivative_filter: {g.derivative_filter:g}, antiwindup_time: {g.antiwindup_time:.{digits - 2}g}}}"]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--experiment", default="paper")
    parser.add_argument("--delay", type=float, default=0.0, help="actuation delay in the loop model (s)")
    parser.add_argument("--margin", type=float, default=2.0, help="gain margin as a factor (2: 6 dB)")
    args = parser.parse_args(argv)
    exp = compose(args.experiment, "pid")
    print(controller_file(exp, retune(exp, args.delay, args.margin), args.margin), end="")
    return 0
