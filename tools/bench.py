"""Benchmarks (not tests): one controller step, one plant step, the in-process experiment.
Prints the figures with the machine they were measured on."""
from __future__ import annotations

import os
import platform
import time

from neural_block_control.app.simulate import run_in_process
from neural_block_control.params import factory
from neural_block_control.params.experiment import compose, controller_node


def per_call(fn, n: int) -> float:
    best = float("inf")
    for _ in range(3):
        start = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - start) / n)
    return best


def main() -> None:
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}")
    exp = compose("paper", "neural")
    ctrl = factory.joint_controller(exp.controllers["shoulder"], controller_node("shoulder"))
    ctrl.reset(0.0, 0.0)
    state = {"k": 0}

    def controller_step() -> None:
        state["k"] += 1
        k = state["k"]
        ctrl.step(0.3 + 1e-4 * (k % 50), 0.1, [0.3, 0.3001, 0.3002])

    print(f"controller step (identifier update + control law, one joint): "
          f"{1e6 * per_call(controller_step, 20000):.1f} us")
    _, plant = factory.plant(exp.plant)
    print(f"plant step ({exp.plant['substeps']} substeps, {exp.plant['dynamics']}): "
          f"{1e6 * per_call(lambda: plant.step([1.0, 0.5]), 5000):.1f} us")
    for controller in ("neural", "pid", "computed_torque"):
        run = compose("paper", controller)
        _, metrics = run_in_process(run)
        print(f"paper experiment in-process, {controller}: {metrics['steps']} steps in "
              f"{metrics['wall_time_s']:.3f} s = {metrics['sim_time_s'] / metrics['wall_time_s']:.0f}x real time")


if __name__ == "__main__":
    main()
