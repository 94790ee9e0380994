"""Benchmarks (not tests): one controller step, one plant step, the in-process experiment.
Prints the figures with the machine they were measured on."""
from __future__ import annotations

import os
import platform
import time

from neural_block_control.app.simulate import run_in_process
from neural_block_control.core.references import PreviewWindow
from neural_block_control.params import factory
from neural_block_control.params.experiment import Experiment, compose, controller_node


def per_call(fn, n: int) -> float:
    best = float("inf")
    for _ in range(3):
        start = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - start) / n)
    return best


def controller_step_s(exp: Experiment, joint: str = "shoulder") -> float:
    """One controller step on the inputs it had in the closed loop: the in-process run's
    states, reference windows and applied torques, fed again to a fresh controller, which
    then answers exactly as in the run (checked), so every sample is a real identifier update
    and control law (not a refusal: on made-up inputs the guards latch within a second)."""
    log, _ = run_in_process(exp)
    i, T = exp.joints.index(joint), exp.sample_time
    window = PreviewWindow(factory.reference(exp.references[joint]), T)
    applied = [0.0] + log.effort[:-1, i].tolist()  # a state carries the previous sample's torque
    inputs = [(float(log.position[k, i]), float(log.velocity[k, i]), window(k), applied[k], k)
              for k in range(log.steps)]
    best = float("inf")
    for _ in range(3):
        ctrl = factory.joint_controller(exp.controllers[joint], controller_node(joint))
        ctrl.reset(inputs[0][0], inputs[0][1])
        step = ctrl.step
        start = time.perf_counter()
        efforts = [step(*args).effort for args in inputs]
        best = min(best, (time.perf_counter() - start) / len(inputs))
        assert efforts == log.effort[:, i].tolist() and ctrl.refused == 0, "the replay left the run"
    return best


def main() -> None:
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}")
    exp = compose("paper", "neural")
    print(f"controller step (identifier update + control law, one joint): {1e6 * controller_step_s(exp):.1f} us")
    _, plant = factory.plant(exp.plant)
    print(f"plant step ({exp.plant['substeps']} substeps, {exp.plant['dynamics']}): "
          f"{1e6 * per_call(lambda: plant.step([1.0, 0.5]), 5000):.1f} us")
    ur5 = compose("paper", "neural", plant="ur5")
    _, arm = factory.plant(ur5.plant)
    hold = [0.0] * arm.n
    print(f"plant step, UR5 ({ur5.plant['substeps']} substeps, {ur5.plant['dynamics']}, {arm.n}-joint array path, "
          f"{arm.integration}): "
          f"{1e6 * per_call(lambda: arm.step(hold), 2000):.1f} us")
    for controller in ("neural", "pid", "computed_torque"):
        run = compose("paper", controller)
        _, metrics = run_in_process(run)
        print(f"paper experiment in-process, {controller}: {metrics['steps']} steps in "
              f"{metrics['wall_time_s']:.3f} s = {metrics['sim_time_s'] / metrics['wall_time_s']:.0f}x real time")
    _, metrics = run_in_process(ur5)
    print(f"UR5 experiment in-process, neural ({arm.n} joints): {metrics['steps']} steps in "
          f"{metrics['wall_time_s']:.3f} s = {metrics['sim_time_s'] / metrics['wall_time_s']:.1f}x real time")


if __name__ == "__main__":
    main()
