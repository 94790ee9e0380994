"""What the loop does to a joint whose encoder counts the wrong way, or at the wrong scale
(commissioning errors).

    .venv/bin/python tools/wrong_way.py [--joint elbow] [--controller neural] [--duration 3]
                                        [--scale -1] [--set NODE.PARAM=VALUE ...]

The paper's experiment in one process (app/simulate.py: the bridges' own plant side over the
simulated arm), with one joint measured as -q and -dq: the encoder or the motor wired the
other way round, so a positive torque moves the joint negative as the loop sees it.
`--scale S` measures it as S q and S dq instead (-1, the default, is the wrong way; 0.5 an
encoder that reads half the motion, a gear ratio or a decoding off by 2). Printed:
the joint's true peak speed, how far it went, the end-stop strikes and what the safety layer
did. `--set` gives the commissioning limits to try (docs/hardware_bridge.md, "Before the
first arming"), e.g.

    --set plant_sim.elbow.effort_limit=3 --set elbow_controller.tau_max=3 \\
    --set "plant_sim.safety.velocity_max=[3.0,2.0]"

The safety layer stops such a joint (loop/safety.py, the wrong-way rule: docs/hardware_bridge.md,
"Safety layer"); this study gives the figures of that. It wraps the simulated arm's
measurement, which is not a fault the simulated bridge can inject (the drive emulator can:
`--encoder-inverted JOINT`)."""
from __future__ import annotations

import argparse
import json

import numpy as np

from neural_block_control.app.simulate import run_in_process
from neural_block_control.loop import backend as backend_module
from neural_block_control.params.experiment import compose


def wrong_way_run(joint: str, controller: str, duration: float, overrides: list[str], scale: float = -1.0) -> dict:
    """One in-process run with `joint` measured as `scale` times its motion (-1: the wrong
    way): the figures printed by main()."""
    if not np.isfinite(scale) or scale == 0.0:
        raise ValueError(f"--scale {scale!r}: must be a finite number other than 0")
    exp = compose("paper", controller, overrides=[f"plant_sim.duration={duration}", *overrides])
    i = exp.joints.index(joint)
    read = backend_module.SimulatedArm.read

    def scaled(self, k):
        sample = read(self, k)
        sample.q[i], sample.dq[i] = scale * sample.q[i], scale * sample.dq[i]
        return sample

    backend_module.SimulatedArm.read = scaled
    try:
        log, metrics = run_in_process(exp)
    finally:
        backend_module.SimulatedArm.read = read
    measured = np.asarray(log.position)[:, i]
    q = measured / scale   # the true positions and speeds (the log has the measured)
    speed = np.abs(np.asarray(log.velocity)[:, i] / scale)
    reference = np.asarray(log.reference)[:, i]
    safety = metrics.get("safety", {})
    return {"joint": joint, "scale": scale, "peak_speed_rad_s": float(np.nanmax(speed)),
            "peak_speed_at_s": float(np.nanargmax(speed) * exp.sample_time),
            "travel_rad": float(np.nanmax(np.abs(q - q[0]))),
            "range_rad": [float(np.nanmin(q)), float(np.nanmax(q))],
            "measured_range_rad": [float(np.nanmin(measured)), float(np.nanmax(measured))],
            "reference_range_rad": [float(np.nanmin(reference)), float(np.nanmax(reference))],
            "end_stop_strikes": {k: v for k, v in metrics.get("end_stops", {}).items() if k != "events"},
            "safety_state": safety.get("state", "active"), "safety_events": safety.get("events", []),
            "left_active_at_s": safety.get("left_active_at_s")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--joint", default="elbow")
    ap.add_argument("--controller", default="neural")
    ap.add_argument("--duration", type=float, default=3.0)
    ap.add_argument("--scale", type=float, default=-1.0,
                    help="the joint measured as SCALE x its motion (default -1: the wrong way)")
    ap.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE")
    args = ap.parse_args()
    result = wrong_way_run(args.joint, args.controller, args.duration, args.set, args.scale)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
