"""The topics of a run (docs/ros_interface.md), by name and type (ROS-free)."""
from __future__ import annotations

from typing import Iterable

CLOCK = "/clock"
JOINT_STATES = "/joint_states"
STEP_TIMING = "/plant_sim/step_timing"
#: the bridge's safety state (std_msgs/String, latched; every bridge runs as plant_sim): the
#: joint controllers' default arm_state_topic
SAFETY_STATE = "/plant_sim/safety_state"
JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"
TRAJECTORY_TYPE = "trajectory_msgs/msg/JointTrajectory"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"
STRING_TYPE = "std_msgs/msg/String"
PER_JOINT = {"state": JOINT_STATE_TYPE, "effort_command": JOINT_STATE_TYPE,
             "reference": TRAJECTORY_TYPE, "controller_signals": JOINT_STATE_TYPE}


def joint_topic(joint: str, what: str) -> str:
    return f"/{joint}/{what}"


def run_topics(joints: Iterable[str]) -> dict[str, str]:
    """Every topic a run publishes: name -> type, in a stable order. The safety state is
    among them, so that a bag replayed into controllers suspends and re-arms them as the run
    did (the step_timing rows carry the state as a code, for analysis)."""
    topics = {CLOCK: CLOCK_TYPE, JOINT_STATES: JOINT_STATE_TYPE, STEP_TIMING: JOINT_STATE_TYPE,
              SAFETY_STATE: STRING_TYPE}
    for joint in joints:
        for what, msgtype in PER_JOINT.items():
            topics[joint_topic(joint, what)] = msgtype
    return topics


def report_topics(joints: Iterable[str]) -> dict[str, str]:
    """What `nbc report` needs: the controller signals (Figs. 3-7), step timing (latency),
    and, for controllers without signals, state, command and reference."""
    topics = {STEP_TIMING: JOINT_STATE_TYPE}
    for joint in joints:
        for what in ("controller_signals", "state", "effort_command", "reference"):
            topics[joint_topic(joint, what)] = PER_JOINT[what]
    return topics


def joints_in(topic_names: Iterable[str]) -> list[str]:
    """Joints that have a /<joint>/state, /<joint>/controller_signals or /<joint>/effort_command,
    in first-seen order."""
    found: list[str] = []
    for name in topic_names:
        parts = name.strip("/").split("/")
        if len(parts) == 2 and parts[1] in ("state", "controller_signals", "effort_command") \
                and parts[0] not in found and parts[0] != "plant_sim":
            found.append(parts[0])
    return found
