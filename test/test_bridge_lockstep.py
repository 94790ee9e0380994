"""Lockstep over DDS with an actuation delay equals the in-process loop with the same delay:
command k acts at k T + actuation_delay on simulated time in both (sim_plant's DelayLine).

The in-process loop (app/simulate.py) applies the delay once the delay-aware work lands
there; until then this test skips, saying so (docs/hardware_bridge.md, "Actuation delay")."""
from __future__ import annotations

import numpy as np
import pytest

from neural_block_control.app.simulate import run_in_process
from neural_block_control.params.experiment import compose

from ros_helpers import nbc, read_csv, ros_env

pytestmark = pytest.mark.ros

DURATION = 1.0
DELAY = 0.0011   # s: 0.44 of a 2.5 ms sample


def test_lockstep_with_an_actuation_delay_equals_the_in_process_run(tmp_path):
    overrides = [f"plant_sim.duration={DURATION}", f"plant_sim.actuation_delay={DELAY}"]
    log, _ = run_in_process(compose("paper", "neural", overrides=overrides))
    undelayed, _ = run_in_process(compose("paper", "neural", overrides=overrides[:1]))
    if np.array_equal(log.position, undelayed.position):
        pytest.skip("the in-process loop (app/simulate.py) does not apply plant_sim.actuation_delay yet")
    result = nbc("run", "--experiment", "paper", "--controller", "neural", "--mode", "lockstep",
                 "--duration", str(DURATION), "--set", f"plant_sim.actuation_delay={DELAY}", "--no-bag",
                 "--out", str(tmp_path), "--quiet", env=ros_env())
    assert result.returncode == 0, result.stdout + result.stderr
    ros = read_csv(tmp_path / "trajectory.csv")
    for i, joint in enumerate(log.joints):
        np.testing.assert_array_equal(ros[f"{joint}_position"], log.position[:, i])
        np.testing.assert_array_equal(ros[f"{joint}_effort"], log.effort[:, i])
