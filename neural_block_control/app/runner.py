"""`nbc run`: the experiment over ROS 2, every node a separate OS process.

    nbc run --experiment paper --controller neural --mode lockstep --out results/ros

1. compose and validate the experiment (experiment.compose): a bad configuration exits with
   status 2 before any process starts; write the merged parameters to OUT/parameters.yaml;
2. interpret a launch file generated for the experiment's joints into OUT/launch/ (or
   --launch-file, e.g. launch/paper_experiment.launch.yaml) for the node list and
   its parameter files, append OUT/parameters.yaml to each node's --params-file list;
3. start a monitor node in this process, then every node as its own process and process
   group, with its own ROS_DOMAIN_ID (a free one unless --domain-id) and localhost-only
   discovery, its output in OUT/logs/<name>.log. The monitor subscribes (raw) to
   step_timing for the progress and, without a bag (--no-bag), to controller_signals and
   /joint_states too: while the recorder records them, every further reader of a topic costs
   its publisher and the two cores CPU on every sample, so the run's figures are read from
   the bag afterwards;
4. show progress, wait for the plant to end its run (or the wall-clock limit, or a node to
   die), stop every process by its pid (SIGINT, then SIGTERM, then SIGKILL), and write
   OUT/metrics.json and OUT/trajectory.csv from the run's series (loop/series.py): read
   from the bag by the loader `nbc report` uses, or (--no-bag) from the topics the monitor
   took live, decoded by the same MessageFeed. --live-monitor takes them live while
   recording too and writes OUT/metrics_live.json: a check that the record is the run.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

from neural_block_control.app import bridges, isolation
from neural_block_control.app.cpu import CpuMeter, cpu_seconds
from neural_block_control.app.isolation import free_domain_id  # noqa: F401  (the tests' domains)
from neural_block_control.app.launch_file import ProcessSpec, find_executable, load
from neural_block_control.app.monitor import READY_TOPIC, Monitor
from neural_block_control.app.simulate import write_trajectory_csv
from neural_block_control.bag import loader
from neural_block_control.loop.series import Collector, RunSeries
from neural_block_control.loop.teardown import EXIT_TEARDOWN_HUNG
from neural_block_control.params import files as cfg
from neural_block_control.params.experiment import (
    CT_NODE,
    PLANT_NODE,
    Experiment,
    compose,
    controller_node,
    reference_node,
)
from neural_block_control.params.schema import GENERATOR_PRIORITY, LOOP_PRIORITY

MODES = ("lockstep", "realtime")
#: niceness of the recorder process
RECORDER_NICE = 10
#: upper bound of --timeout and of the default wall-clock limit (s)
MAX_TIMEOUT_S = 24 * 3600.0


class RunError(RuntimeError):
    """The run did not complete (a node died, the wall-clock limit passed, ...)."""


# ------------------------------------------------------------------------------ processes
@dataclass
class Process:
    spec: ProcessSpec
    popen: subprocess.Popen
    log_path: Path
    stop_signal: str = ""

    @property
    def name(self) -> str:
        return self.spec.name

    def tail(self, lines: int = 15) -> str:
        try:
            text = self.log_path.read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join("    " + line for line in text[-lines:])


def start(spec: ProcessSpec, env: dict[str, str], logs: Path, cwd: Path) -> Process:
    """One node as its own session and process group, stdout and stderr to logs/<name>.log,
    ended by the kernel when this process dies (isolation.with_parent_death_signal)."""
    log_path = logs / f"{spec.name}.log"
    with open(log_path, "wb") as log:
        popen = subprocess.Popen(isolation.with_parent_death_signal(spec.command), env={**env, **spec.env},
                                 stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=cwd,
                                 start_new_session=True)
    return Process(spec, popen, log_path)


class Supervisor:
    """The run's supervisor process (app/supervisor.py): told of every child, it kills the
    ones left and removes the run's shared-memory files when this process ends its run or
    dies, even by SIGKILL."""

    def __init__(self, domain: int, log: Path) -> None:
        """log: its stderr (what it did, and any error), which outlives a killed runner."""
        from neural_block_control.app.supervisor import start_time

        self._start_time = start_time
        log.parent.mkdir(parents=True, exist_ok=True)
        with open(log, "wb") as stderr:
            self.popen = subprocess.Popen([sys.executable, "-m", "neural_block_control.app.supervisor",
                                           "--runner", str(os.getpid()), "--domain", str(domain)],
                                          stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=stderr,
                                          start_new_session=True)

    def watch(self, pid: int) -> None:
        started = self._start_time(pid)
        if started is not None and self.popen.stdin is not None:
            self.popen.stdin.write(f"{pid} {started}\n".encode())
            self.popen.stdin.flush()

    def finish(self, timeout: float = 10.0) -> dict[str, Any]:
        """Close its pipe (every child is stopped by now) and take its report."""
        try:
            out, _ = self.popen.communicate(timeout=timeout)
            return json.loads(out.decode() or "{}")
        except (subprocess.TimeoutExpired, ValueError):
            self.popen.kill()
            self.popen.wait()
            return {}


def stop_all(processes: Sequence[Process], *, interrupt_timeout: float = 3.0,
             terminate_timeout: float = 2.0) -> None:
    """SIGINT every running process (by pid), then SIGTERM those still running, then SIGKILL
    their process group; records which signal ended each one."""
    for sig, timeout, label in ((signal.SIGINT, interrupt_timeout, "SIGINT"),
                                (signal.SIGTERM, terminate_timeout, "SIGTERM"),
                                (signal.SIGKILL, 2.0, "SIGKILL")):
        running = [p for p in processes if p.popen.poll() is None]
        if not running:
            return
        for p in running:
            try:
                if sig == signal.SIGKILL:
                    os.killpg(p.popen.pid, sig)  # the group is the process's own (its pid)
                else:
                    os.kill(p.popen.pid, sig)
                p.stop_signal = label
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + timeout
        for p in running:
            try:
                p.popen.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass


def run_over(codes: Sequence[int | None], plant: int) -> tuple[bool, int | None]:
    """Whether the run's loop is over, and the index of the child that ended it wrongly (None:
    none did), from one reading of every child's exit status (None: still running; `plant`:
    the plant's index). The plant ends a whole run with 0, or with EXIT_TEARDOWN_HUNG when it
    ended its run and then the middleware hung (whether the run is whole: its record); any
    other child that ended while the plant runs died early. One reading, since a status read
    twice can change in between: a plant read as running, then as ended, would be a child that
    died early."""
    if codes[plant] is not None:
        return True, None if codes[plant] in (0, EXIT_TEARDOWN_HUNG) else plant
    dead = next((i for i, code in enumerate(codes) if code is not None), None)
    return dead is not None, dead


# ------------------------------------------------------------------------------ the run
@dataclass
class RunOptions:
    experiment: str = "paper"
    controller: str = "neural"
    mode: str = "lockstep"
    out: Path = Path("results/ros")
    duration: float | None = None
    scenarios: list[str] = field(default_factory=list)
    overrides: list[str] = field(default_factory=list)
    plant: str | None = None
    domain_id: int | None = None
    timeout: float | None = None
    launch_file: Path | None = None
    launch_arguments: dict[str, str] = field(default_factory=dict)
    rt_priority: int | None = None  # thread_priority of the loop's nodes (None: the config's)
    allow_domain_0: bool = False  # the default domain, where robots live: refused unless asked
    keep_env: list[str] = field(default_factory=list)  # variables kept though isolation removes them
    allow_network: bool = False  # keep the discovery variables, discovery beyond localhost
    record: bool = True          # record every topic of the run into OUT/bag
    expected_delay: str | None = None  # "auto" or seconds: the neural controllers' expected_delay
    bridge: bridges.BridgeOptions = field(default_factory=bridges.BridgeOptions)  # app/bridges.py
    hosts: bool = False          # each controller in a network namespace of its own (app/hosts.py)
    live_monitor: bool = False   # recording: take the topics live too (OUT/metrics_live.json)


#: p50 from a sample instant to its command's arrival at the plant, realtime over DDS on this
#: machine (0.57-0.73 ms, docs/benchmarks.md): what `--expected-delay auto` adds to the declared
#: delay. Not the state-to-command latency (0.3-0.4 ms): the plant's own part, from the
#: instant to the state going out, delays the torque too
ARRIVAL_P50_S = 0.6e-3


#: how far (s) the delay a loop is estimated to have may fall short of, or exceed, what its
#: delay-aware controllers expect before nbc run warns: gains for d held an actual d - 1 ms ..
#: d + 1 ms on the five arms measured, and none held one 1.5 ms shorter (docs/robots.md,
#: "Gains for a delay"; docs/delay.md, "Choosing expected_delay")
DELAY_MISMATCH_S = 1.0e-3
#: the delay (s) above which nbc run warns about the delay-free law (expected_delay 0): it held
#: 1.5 ms on the ITL arm, 1.7 ms on the double pendulum and the UR5, 1 ms on the Panda, and
#: chattered or stopped at 2.5 ms on all (docs/delay.md, "The problem"; docs/robots.md)
DELAY_FREE_LAW_S = 1.5e-3


def estimated_delay(exp: Experiment, mode: str, bridge_delay: float = 0.0) -> float:
    """The delay from a sample instant to its torque acting that this run's loop is estimated
    to have: the arm's declared actuation_delay plus, in realtime, the typical p50 from the
    instant to the command's arrival and the bridge's declared delay (what `auto` gives)."""
    return float(exp.plant["actuation_delay"]) + (ARRIVAL_P50_S + bridge_delay if mode == "realtime" else 0.0)


def expected_delay_overrides(exp: Experiment, value: str, mode: str, bridge_delay: float = 0.0) -> list[str]:
    """`--expected-delay`: seconds, or auto = the arm's declared actuation_delay plus, in
    realtime, the typical p50 from the sample instant to the command's arrival and the
    bridge's declared delay (app/bridges.py; docs/delay.md, "Choosing expected_delay"); for the
    neural controllers (a PID is retuned for a delay instead)."""
    if value == "auto":
        delay = estimated_delay(exp, mode, bridge_delay)
    else:
        try:
            delay = float(value)
        except ValueError:
            raise ValueError(f"--expected-delay {value!r}: must be auto or a number of seconds") from None
    return [f"{controller_node(j)}.expected_delay={delay!r}" for j, values in exp.controllers.items()
            if values["controller_type"] == "neural"]


def undelayed_gains_warning(exp: Experiment) -> str | None:
    """The neural controllers given an expected_delay whose gains are the delay-free law's
    (k2 = 0, the dead-beat manifold (25): neural.yaml, or `nbc tune` without --expected-delay):
    the predictor then applies the committed torque with a w2' made to over-estimate the input
    gain, and the loop holds only within about 0.5 ms of the expected delay on the ITL arm; on
    other arms it ran away at the delay it expected (docs/robots.md, "Gains for a delay").
    None when there is none such."""
    lacking = [controller_node(j) for j, v in exp.controllers.items()
               if v["controller_type"] == "neural" and v["expected_delay"] > 0.0 and v["k2"] == 0.0]
    if not lacking:
        return None
    return (f"{', '.join(lacking)}: expected_delay set on gains made for no delay (k2 0): the delay-aware "
            "law holds them only near the delay they expect; use gains for the delay (`nbc tune --plant ARM "
            "--expected-delay SECONDS`, or config/controllers/neural_delay.yaml on the ITL arm; docs/robots.md, "
            "\"Gains for a delay\")")


def delay_mismatch_warning(exp: Experiment, mode: str, bridge_delay: float = 0.0) -> str | None:
    """The neural controllers whose expected_delay is more than DELAY_MISMATCH_S off the delay
    this loop is estimated to have (estimated_delay): the delay-aware law chatters at the
    effort limit on a loop much shorter than it expects (until the bridge's chatter guard
    latches damping) and on one much longer; and those expecting none (the paper's law) on a
    loop estimated above DELAY_FREE_LAW_S. A warning: a bridge this package does not know, or
    a real drive, may have another delay than it declares; `nbc conform` measures it."""
    actual = estimated_delay(exp, mode, bridge_delay)
    neural = {controller_node(j): v["expected_delay"] for j, v in exp.controllers.items()
              if v["controller_type"] == "neural"}
    said = []
    free = [node for node, d in neural.items() if d == 0.0]
    if actual > DELAY_FREE_LAW_S and free:
        said.append(f"{', '.join(free)}: the paper's law (expected_delay 0) on a {mode} loop estimated at "
                    f"{1e3 * actual:.3g} ms; it holds about {1e3 * DELAY_FREE_LAW_S:.3g} ms: give `--expected-delay "
                    "auto` and gains for the delay")
    off = {node: d for node, d in neural.items() if d > 0.0 and abs(d - actual) > DELAY_MISMATCH_S}
    if off:
        expects = sorted(set(off.values()))
        said.append(f"{', '.join(off)}: expected_delay {', '.join(f'{1e3 * d:.3g}' for d in expects)} ms, but "
                    f"this {mode} loop is estimated at {1e3 * actual:.3g} ms (plant_sim.actuation_delay"
                    f"{', the arrival over DDS and the bridge' if mode == 'realtime' else ''}): the delay-aware "
                    "law holds about 1 ms either way; give gains made for the loop's delay (`nbc tune "
                    "--expected-delay`; neural.yaml where there is none), or check the delay (`nbc conform` "
                    "measures it)")
    return "; ".join(said) + ' (docs/robots.md, "Gains for a delay")' if said else None


def watchdog_lag_warning(exp: Experiment, mode: str, bridge_delay: float = 0.0) -> str | None:
    """In realtime: the neural controllers whose expected_delay, less the arm's and the
    bridge's declared delays (what acts after a command has reached the bridge), puts their
    commands' arrival more samples after the instant than the bridge's watchdog_max_lag lets
    count as answers. If the delay is right, every command of theirs comes too late to feed
    the watchdog, which then latches damping watchdog_periods in (docs/hardware_bridge.md,
    "Choosing watchdog_periods"). None when every controller is within it. A warning, not an
    error: a bridge this package does not know may act later than it declares."""
    if mode != "realtime":
        return None
    T, max_lag = exp.sample_time, int(exp.plant["watchdog_max_lag"])
    after_arrival = float(exp.plant["actuation_delay"]) + bridge_delay
    late = {j: v["expected_delay"] - after_arrival for j, v in exp.controllers.items()
            if v["controller_type"] == "neural" and v["expected_delay"] - after_arrival >= (max_lag + 1) * T}
    if not late:
        return None
    worst = max(late.values())
    lag = int(worst // T)   # samples from the command's own to the one the bridge is in at its arrival
    raise_too = "" if lag <= int(exp.plant["watchdog_periods"]) else f" and watchdog_periods to {lag} or more"
    return (f"{', '.join(controller_node(j) for j in late)}: expected_delay puts the arrival of "
            f"{'their' if len(late) > 1 else 'its'} commands at "
            f"the bridge up to {1e3 * worst:.3g} ms ({lag} samples) after the sample instant, later than "
            f"watchdog_max_lag {max_lag} lets the watchdog count: it would latch damping; raise "
            f"{PLANT_NODE}.watchdog_max_lag to {lag}{raise_too}, or check the delay (docs/hardware_bridge.md, "
            f"\"Choosing watchdog_periods\")")


def compose_run(options: RunOptions) -> Experiment:
    """compose() with the run's mode and what the monitor needs; checks every node agrees
    on the mode."""
    if options.mode not in MODES:
        raise ValueError(f"--mode {options.mode!r}: must be one of {', '.join(MODES)}")
    bridges.check(options.bridge, options.mode)
    bridge_delay = bridges.declared_delay(options.bridge)
    if options.timeout is not None and not 0.0 < options.timeout <= MAX_TIMEOUT_S:
        raise ValueError(f"--timeout {options.timeout!r}: must be > 0 and at most {MAX_TIMEOUT_S:.0f} s (24 h)")
    if options.domain_id is not None:
        isolation.check_domain(options.domain_id, options.allow_domain_0)
    extra = [f"/**.mode={options.mode}"]
    if options.rt_priority is not None:
        if not 0 <= options.rt_priority <= 99:
            raise ValueError(f"--rt-priority {options.rt_priority}: must be 0 (off) .. 99")
        extra.append(f"/**.thread_priority={options.rt_priority}")
    if options.duration is not None:
        extra.append(f"{PLANT_NODE}.duration={options.duration!r}")
    exp = compose(options.experiment, options.controller, plant=options.plant,
                  scenarios=options.scenarios, overrides=[*extra, *options.overrides])
    if options.expected_delay is not None:
        delays = expected_delay_overrides(exp, options.expected_delay, options.mode, bridge_delay)
        exp = compose(options.experiment, options.controller, plant=options.plant,
                      scenarios=options.scenarios, overrides=[*extra, *options.overrides, *delays])
    modes = {PLANT_NODE: exp.plant["mode"], **{controller_node(j): v["mode"] for j, v in exp.controllers.items()}}
    if exp.computed_torque is not None:
        modes[CT_NODE] = exp.computed_torque["mode"]
    wrong = {node: mode for node, mode in modes.items() if mode != options.mode}
    if wrong:
        raise ValueError(f"--mode {options.mode}: but " + ", ".join(f"{n}.mode is {m!r}" for n, m in wrong.items()))
    if exp.steps == 0:
        raise ValueError("plant_sim.duration is 0 (run until stopped): nbc run needs a finite --duration")
    if options.rt_priority is not None:  # the generators stay below the loop (params/schema.py)
        for joint in exp.joints:
            exp.params.setdefault(reference_node(joint), {})["thread_priority"] = generator_priority(options.rt_priority)
    exp.notes += [f"warning: {said}" for said in (watchdog_lag_warning(exp, options.mode, bridge_delay),
                                                   undelayed_gains_warning(exp),
                                                   delay_mismatch_warning(exp, options.mode, bridge_delay)) if said]
    # the plant starts once the monitor is matched with every publisher it records
    exp.params.setdefault(PLANT_NODE, {})["wait_for_subscribers"] = [READY_TOPIC]
    exp.plant["wait_for_subscribers"] = [READY_TOPIC]
    return exp


def generator_priority(loop: int) -> int:
    """The reference generators' SCHED_FIFO priority for the loop's `loop` (0: off): below it,
    so a generator's wake-up never takes a core from the plant or a controller."""
    return max(1, loop - (LOOP_PRIORITY - GENERATOR_PRIORITY)) if loop > 0 else 0


def recorder_spec(exp: Experiment, mode: str, out: Path, params_dir: Path) -> tuple[ProcessSpec, Path]:
    """The recorder of the run: every topic into OUT/bag, with the run's description in
    metadata.yaml's custom_data (what `nbc report` needs beyond the topics). A bag left by an
    earlier run into the same folder is kept, renamed, never overwritten."""
    bag = out / "bag"
    if bag.exists():
        kept = out / f"bag.{time.strftime('%Y%m%d-%H%M%S', time.localtime(bag.stat().st_mtime))}"
        bag.rename(kept)
        print(f"nbc run: the previous bag of {out} is kept as {kept}", file=sys.stderr)
    custom = [f"experiment={exp.name}", f"controller={exp.controller}", f"mode={mode}",
              f"sample_time={exp.sample_time!r}", f"metrics_from={exp.runner['metrics_from']!r}",
              f"robot={exp.runner['robot']}", "joints=" + ",".join(exp.joints),
              *(f"effort_limit.{j}={limit!r}" for j, limit in exp.effort_limits.items())]
    ready = out / "logs" / "recorder.ready"
    ready.unlink(missing_ok=True)
    params_dir.mkdir(parents=True, exist_ok=True)
    params = params_dir / "recorder.yaml"
    params.write_text(cfg.dump({"recorder": {"output": str(bag.resolve()), "joints": list(exp.joints),
                                             "custom_data": custom, "ready_file": str(ready.resolve())}}))
    argv = [str(find_executable("neural_block_control", "recorder")),
            "--ros-args", "-r", "__node:=recorder", "--params-file", str(params.resolve())]
    # niced: it reads through a deep history (depth 10000), so it can yield the CPU to the loop
    nice = ["nice", "-n", str(RECORDER_NICE)]
    return ProcessSpec(name="recorder", argv=argv, package="neural_block_control", executable="recorder",
                       param_files=[str(params)], prefix=nice), ready


def launch_arguments(exp: Experiment, mode: str) -> dict[str, str]:
    """The launch file's arguments that give compose()'s file list: robot, controller,
    experiment and first scenario file (further scenarios come with parameters.yaml)."""
    robot, controller, experiment, *scenarios = exp.files
    nominal = cfg.config_dir() / "scenarios" / "nominal.yaml"
    return {"controller": exp.controller, "mode": mode, "robot_file": str(robot),
            "controller_file": str(controller), "experiment_file": str(experiment),
            "scenario_file": str(scenarios[0] if scenarios else nominal)}


def generated_launch_file(exp: Experiment, out: Path) -> Path:
    """OUT/launch/<robot>.launch.yaml: the node list from the experiment's joints (for the
    ITL arm it starts what launch/paper_experiment.launch.yaml starts)."""
    from neural_block_control.app.launch_file import generate

    robot = str(exp.runner["robot"])
    path = out / "launch" / f"{robot}.launch.yaml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(generate(exp.joints, robot=robot, experiment=exp.name))
    return path


def _hosts(options: RunOptions, specs: list[ProcessSpec], env: dict[str, str]) -> Any:
    """--hosts: the run's namespaces made, its processes placed, nbc in the control host."""
    from neural_block_control.app import hosts as hosts_mod

    ok, why = hosts_mod.available()
    if not ok:
        raise ValueError(f"--hosts: {why}")
    hosts = hosts_mod.Hosts(sorted({hosts_mod.host_of(s) for s in specs}))
    hosts.start()
    hosts.place(specs)
    hosts.enter_control()
    return hosts


def run(options: RunOptions, progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """The whole run; returns metrics.json's document. ValueError: bad configuration (nothing
    started); RunError: the run failed (processes stopped, partial results written)."""
    exp = compose_run(options)
    from neural_block_control.app.feasibility import announce

    announce(exp)  # what compose generated, and references that need more than a joint's limit
    out = options.out.resolve()  # the nodes run with OUT as their working directory
    generated = out / "launch_params"
    arguments = {**launch_arguments(exp, options.mode), **options.launch_arguments}
    fixed = {"controller", "mode"} & set(options.launch_arguments)
    if fixed:
        raise ValueError(f"--launch-arg {', '.join(sorted(fixed))}: given by --controller/--mode")
    if options.launch_arguments.get("plant", "plant_sim") != "plant_sim" and options.bridge.kind == "sim":
        # the bridge would wait for a drive (or a controller_manager) that nothing here starts
        raise ValueError(f"--launch-arg plant={options.launch_arguments['plant']}: nbc run starts no drive for it; "
                         "--bridge udp or --bridge ros2_control runs the bridge over a simulated one, and "
                         "`ros2 launch ... plant:=...` runs it against your arm")
    claim = isolation.claim_domain(options.domain_id, allow_zero=options.allow_domain_0)
    try:
        isolation.prepare_out(out)  # before anything is written there
        launch_path = options.launch_file or generated_launch_file(exp, out)
        return _run(options, exp, out, claim.domain, load(launch_path, arguments, params_dir=generated),
                    generated, progress)
    finally:
        claim.release()


def _run(options: RunOptions, exp: Experiment, out: Path, domain: int, specs: list[ProcessSpec],
         generated: Path, progress: Callable[[int, int], None] | None) -> dict[str, Any]:
    (out / "logs").mkdir(exist_ok=True)
    parameters = out / "parameters.yaml"
    parameters.write_text(cfg.dump(exp.params))
    for spec in specs:
        spec.argv += ["--params-file", str(parameters.resolve())]
    specs = bridges.with_bridge(specs, options.bridge)
    env, removed = isolation.isolated_env(domain, keep=options.keep_env, allow_network=options.allow_network)
    if removed:
        print(f"nbc run: removed from the run's environment (they could route DDS off this machine or "
              f"change the middleware; --keep-env NAME keeps one): {', '.join(removed)}", file=sys.stderr)
    hosts = _hosts(options, specs, env) if options.hosts else None   # app/hosts.py
    if hosts is not None:
        env = hosts.environment(env)
    # this process hosts the monitor: the same environment as the nodes
    for name in removed:
        os.environ.pop(name, None)
    os.environ.update({k: v for k, v in env.items() if os.environ.get(k) != v})
    (out / "processes.json").write_text(json.dumps(
        {"domain_id": domain, "environment_removed": removed,
         "processes": [{"name": s.name, "prefix": s.prefix, "argv": s.argv} for s in specs]}, indent=2) + "\n")

    steps, T = exp.steps, exp.sample_time
    limit = options.timeout if options.timeout is not None else min(60.0 + 10.0 * steps * T, MAX_TIMEOUT_S)
    monitor = Monitor(exp.joints, domain, live=options.live_monitor or not options.record)
    bag = None
    if options.record:
        spec, ready_file = recorder_spec(exp, options.mode, out, generated)
        bag = out / "bag"
        specs.insert(0, spec)
        # the plant's first sample waits for the recorder too: it writes this file once it has
        # subscribed to every topic of the run
        monitor.also_ready = ready_file.exists
    processes: list[Process] = []
    interrupted = {"signal": 0}

    def on_signal(signum: int, _frame: Any) -> None:
        interrupted["signal"] = signum

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    failure = ""
    t0 = time.monotonic()
    cpu0 = time.process_time()
    supervisor = Supervisor(domain, out / "logs" / "supervisor.log")
    meter = CpuMeter()   # the CPU per sample of every process, from the first sample on
    metering = True
    try:
        for spec in specs:
            processes.append(start(spec, env, out / "logs", out))
            supervisor.watch(processes[-1].popen.pid)
        plant = next(p for p in processes if p.name == PLANT_NODE)
        shown = -1
        while True:
            monitor.spin_for(0.1)
            monitor.check_ready()
            done = monitor.samples(T)
            if metering:   # up to the run's last sample (then the flush and teardown: no sample's)
                meter.read({p.name: p.popen.pid for p in processes if p.popen.poll() is None}, done,
                           time.process_time())
                metering = done < steps
            if progress is not None and done != shown:
                progress(min(done, steps), steps)
                shown = done
            if interrupted["signal"]:
                failure = f"interrupted by signal {interrupted['signal']}"
                break
            over, failed = run_over([p.popen.poll() for p in processes], processes.index(plant))
            if failed is not None:
                p = processes[failed]
                early = "" if p is plant else " early"
                failure = f"{p.name} exited{early} with status {p.popen.returncode}:\n{p.tail()}"
            if over:
                break
            if time.monotonic() - t0 > limit:
                failure = f"the run did not finish within the wall-clock limit of {limit:.0f} s"
                break
        if not failure:  # the plant flushed; let the last messages in (realtime can lose states)
            deadline = time.monotonic() + 3.0
            quiet_since, seen = time.monotonic(), monitor.received()
            while not monitor.complete(steps) and time.monotonic() < deadline:
                monitor.spin_for(0.05)
                if monitor.received() != seen:
                    quiet_since, seen = time.monotonic(), monitor.received()
                elif options.mode == "realtime" and monitor.samples(T) >= steps and time.monotonic() - quiet_since > 0.3:
                    break
            monitor.spin_for(0.05)
            if progress is not None:  # recording: the plant ended its run of `steps` with 0
                progress(min(monitor.samples(T), steps) if monitor.live else steps, steps)
    finally:
        cpu = {p.name: cpu_seconds(p.popen.pid) for p in processes}
        stop_all(processes)
        for s, handler in previous.items():
            signal.signal(s, handler)
    wall_total = time.monotonic() - t0
    monitor_cpu = time.process_time() - cpu0
    live = monitor.series(T) if monitor.live else None
    monitor.close()
    cleanup = supervisor.finish()
    series = live
    malformed = dict(monitor.malformed) if monitor.live else {}
    if bag is not None:
        try:
            loaded = loader.load(bag)  # the series `nbc report` gives of this bag
            series, malformed = loaded.series, loaded.malformed
        except (OSError, ValueError) as error:  # the recorder failed
            failure = failure or f"cannot read the run's bag {bag}: {error}"
            series = None
    if series is None:
        series = Collector(exp.joints, T).build()
    if hosts is not None:
        hosts.close()
    limits = dict(exp.effort_limits)
    per_sample = meter.per_sample()
    stops = {p.name: {"exit_code": p.popen.returncode, "stopped_by": p.stop_signal or "itself",
                      # (one that ended by itself, as the plant, is gone: its last reading)
                      "cpu_s": cpu.get(p.name) if cpu.get(p.name) is not None
                      else meter.last.get(p.name, (0, None, 0.0))[1],
                      "cpu_per_sample_s": per_sample.get(p.name),
                      **({"teardown_hung": True} if p.popen.returncode == EXIT_TEARDOWN_HUNG else {})}
             for p in processes}
    hung = [name for name, p in stops.items() if p.get("teardown_hung")]
    if hung:
        print(f"nbc run: warning: the middleware's teardown hung in {', '.join(hung)} after the run; "
              f"ended by its teardown limit (loop/teardown.py), the traceback in logs/", file=sys.stderr)
    load = meter.summary(T)
    extra = {"domain_id": domain, "wall_time_total_s": wall_total, "monitor_cpu_s": monitor_cpu,
             "processes": stops, **({"cpu": load} if load else {}),
             "shared_memory_files_removed": len(cleanup.get("removed", [])),
             **({"failure": failure} if failure else {}),
             **({"malformed_messages": malformed} if malformed else {})}
    from neural_block_control.app.output import write_json

    def figures(of: RunSeries) -> dict[str, Any]:
        return of.metrics(experiment=exp.name, controller=exp.controller, mode=options.mode,
                          metrics_from=exp.runner["metrics_from"], effort_limits=limits, extra=extra)

    metrics = figures(series)
    write_json(out / "metrics.json", metrics)
    write_trajectory_csv(series, out / "trajectory.csv")
    if live is not None and bag is not None:  # the check of the record: the live series' figures
        write_json(out / "metrics_live.json", figures(live))
    if failure:
        raise RunError(failure)
    if series.steps != steps:
        raise RunError(f"the run finished but its record has {series.steps} samples of {steps}")
    missing = {k: v for k, v in metrics["missing_messages"].items() if v}
    if missing and (options.mode == "lockstep" or "step_timing" in missing):
        # lockstep is reliable end to end: nothing may be missing. In realtime a state can be
        # dropped on the way (best effort, keep last 1): its sample has no controller signals
        raise RunError(f"the run finished but messages are missing: {missing}")
    return metrics
