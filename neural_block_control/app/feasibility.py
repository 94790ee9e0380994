"""Before a run: what compose generated for the robot, and whether the references can be
followed at all: inverse dynamics along them against each joint's torque limit, on the plant's
own model (payload and friction scale included), their positions against each joint's range,
where the arm has its end stops, and the torques against what the safety layer's safety
controller allows along them (docs/robots.md, "Feasibility")."""
from __future__ import annotations

import sys
from typing import Any

from neural_block_control.loop.safety import SATURATED_SHARE
from neural_block_control.params import factory
from neural_block_control.params import robot_experiment
from neural_block_control.params.experiment import Experiment


def needs(exp: Experiment) -> list[robot_experiment.Need]:
    """Per joint, the torque and speed the experiment's references need of the plant, and
    where the plant's safety controller would bound that torque."""
    robot = factory.robot(exp.plant)
    refs = {j: factory.reference(exp.references[j]) for j in exp.joints}
    safety = factory.safety_config(exp.plant, robot.joint_names, robot.array("effort_limit").tolist(), robot)
    return robot_experiment.check(robot, refs, exp.plant, safety)


def warnings(exp: Experiment) -> list[str]:
    """One line per joint whose reference needs more torque than its limit, leaves its range
    (the simulated arm's end stops, a real arm's hard stops) or needs a torque the safety
    layer's safety controller would bound; and one per joint whose controller stops short of
    its effort limit (below_limit)."""
    return [need.warning() for need in needs(exp) if not need.feasible] + below_limit(exp)


def below_limit(exp: Experiment) -> list[str]:
    """Joints whose controller's tau_max is below the joint's effort limit (SATURATED_SHARE of
    it): the safety layer takes a joint for one driven the wrong way when its torque brakes it
    at the effort limit while it speeds up, and such a controller never commands that."""
    lines = []
    for joint, values in exp.controllers.items():
        limit = exp.effort_limits.get(joint)
        if limit is not None and values["tau_max"] < SATURATED_SHARE * limit:
            lines.append(f"joint {joint}: tau_max {values['tau_max']:g} N m is below its effort limit {limit:g} N m: "
                         "the safety layer stops a joint wired the wrong way when its torque brakes it at the "
                         "effort limit, which this controller never commands; give the bridge the same limit "
                         "(docs/hardware_bridge.md, \"Before the first arming\")")
    return lines


def announce(exp: Experiment, stream: Any = None) -> list[str]:
    """Print the notes of compose and the feasibility warnings (stderr); return the warnings."""
    stream = stream or sys.stderr
    for note in exp.notes:
        print(f"nbc: {note}", file=stream)
    found = warnings(exp)
    for line in found:
        print(f"nbc: warning: {line}", file=stream)
    return found
