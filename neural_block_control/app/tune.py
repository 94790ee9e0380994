"""`nbc tune --plant X --out DIR`: controller parameter files for an arm, derived from its model
(or, with --from-bag, from a recorded excitation run: bag/estimate.py, or bag/rigid_body.py with
--kinematics), explained in their comments, then
checked in simulation (docs/robots.md, "Tuning").

    DIR/neural.yaml   the neural block controller of every joint (params/tuning.py)
    DIR/pid.yaml      the decentralized PID of every joint, 6 dB gain margin of the coupled loop
    DIR/tune.json     what was derived and what the check measured

Both files are what `nbc simulate/run --controller FILE` take.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import yaml

from neural_block_control.app.output import metrics_table, write_json
from neural_block_control.params import factory, tuning
from neural_block_control.params.experiment import Experiment, compose, controller_node

SATURATION_LIMIT = 0.01   # the check: at most 1 % of samples saturated where feasible
MAX_EXPECTED_DELAY_S = 0.05  # --expected-delay: 50 ms, far beyond any loop these gains hold
MAX_MARGIN_SCALE = 16.0


@dataclass
class TuneOptions:
    plant: str | None = None
    out: Path = Path("results/tune")
    experiment: str = "paper"
    duration: float | None = None
    scenarios: list[str] = field(default_factory=list)
    overrides: list[str] = field(default_factory=list)
    from_bag: Path | None = None
    kinematics: str | None = None     # with from_bag: the arm whose URDF gives the kinematics
    check: bool = True
    expected_delay: float = 0.0       # s from the sample instant to the torque acting: gains for it


@dataclass
class Tuned:
    """What tuning derived for an arm."""

    robot: str
    source: str
    sample_time: float
    estimates: list[tuning.JointEstimate]
    masses: list[np.ndarray]
    wn: np.ndarray
    margin: float                    # the smallest gain scale that destabilizes the coupled loop
    expected_delay: float = 0.0      # the delay both controllers' gains are for (s)
    neural: dict[str, dict[str, Any]] = field(default_factory=dict)
    neural_comments: dict[str, list[str]] = field(default_factory=dict)
    pid: dict[str, dict[str, Any]] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        T = self.sample_time
        return {"robot": self.robot, "source": self.source, "sample_time_s": T,
                "expected_delay_s": self.expected_delay,
                "gain_margin_db": 20.0 * math.log10(self.margin),
                "joints": {e.joint: {"input_gain_over_T": [x / T for x in e.input_gain], "inertia": e.inertia,
                                     "viscous_friction": e.viscous_friction, "coulomb_friction": e.coulomb_friction,
                                     "w2_prime": self.neural[e.joint]["w2_prime"],
                                     "ekf2_q": self.neural[e.joint]["ekf2"]["q"],
                                     "pid_wn": float(w), **{f"pid_{k}": v for k, v in self.pid[e.joint]["pid"].items()}}
                           for e, w in zip(self.estimates, self.wn)}}


def gain_margin(masses: Sequence[np.ndarray], inertia: np.ndarray, wn: np.ndarray, T: float,
                delay: float = 0.0) -> float:
    """The gain scale at which the coupled sampled PID loop (each command acting `delay`
    after its sample instant) first goes unstable (bisection above 1; MAX_MARGIN_SCALE if it
    does not up to there)."""
    if tuning.stable(masses, inertia, wn, T, MAX_MARGIN_SCALE, delay):
        return MAX_MARGIN_SCALE
    return tuning.bracket(lambda scale: tuning.stable(masses, inertia, wn, T, scale, delay), 1.0,
                          MAX_MARGIN_SCALE, ratio=1.002)[1]


def derive(robot_name: str, estimates: list[tuning.JointEstimate], masses: list[np.ndarray],
           source: str, expected_delay: float = 0.0) -> Tuned:
    """Both controllers' gains from per-joint estimates and the mass matrices (for the margin),
    for an arm whose torque acts `expected_delay` after each sample instant: the neural
    controller's delay-aware law (tuning.neural), the PID's bandwidth and margin in the
    delayed loop (docs/delay.md, "A PID that is fair under delay")."""
    T = estimates[0].sample_time
    inertia = np.array([e.inertia for e in estimates])
    wn = tuning.largest_wn(masses, inertia, T, delay=expected_delay)
    tuned = Tuned(robot=robot_name, source=source, sample_time=T, estimates=estimates, masses=masses,
                  wn=wn, margin=gain_margin(masses, inertia, wn, T, expected_delay), expected_delay=expected_delay)
    if tuned.margin < tuning.GAIN_MARGIN:
        raise ValueError(f"the PID's coupled loop keeps only {20 * math.log10(tuned.margin):.1f} dB of gain margin")
    for est, w in zip(estimates, wn):
        tuned.neural[est.joint], tuned.neural_comments[est.joint] = tuning.neural(est, expected_delay)
        tuned.pid[est.joint] = tuning.pid(est, float(w))
    return tuned


def from_model(exp: Experiment, expected_delay: float = 0.0) -> Tuned:
    robot = factory.robot(exp.plant)
    refs = [factory.reference(exp.references[j]) for j in exp.joints]
    estimates, masses = tuning.from_model(robot, refs, exp.sample_time, float(exp.plant["duration"]) or 20.0)
    return derive(robot.name, estimates, masses, "model", expected_delay)


def from_bag(bag: Path | str, robot_name: str = "the recorded arm", kinematics: Experiment | None = None,
             expected_delay: float = 0.0) -> Tuned:
    """The gains of an arm without a model, from a recorded excitation run, by the same rules.
    Without `kinematics` (bag/estimate.py): the estimated T M^-1 of every window stands in for
    the model's M at the workspace's postures, so the PID's margin is that of the coupled loop
    here too. With the experiment of an arm whose kinematics it takes (bag/rigid_body.py): its
    inertial parameters are identified, and M is theirs at the postures of that experiment's
    references, where from_model takes the model's."""
    from neural_block_control.bag.estimate import bag_joints, estimate

    joints, limits = bag_joints(bag)
    if kinematics is not None:
        return _from_bag_kinematics(bag, joints, limits, robot_name, kinematics, expected_delay)
    found = estimate(bag, joints)
    return from_estimate(found, [limits[j] for j in joints], robot_name, f"bag {Path(bag).name}", expected_delay)


def _from_bag_kinematics(bag: Path | str, joints: list[str], limits: dict[str, float], robot_name: str,
                         exp: Experiment, expected_delay: float = 0.0) -> Tuned:
    from neural_block_control.bag.rigid_body import identify
    from sim_plant.model import ArmModel

    robot = factory.robot(exp.plant)
    if list(robot.joint_names) != joints:
        raise ValueError(f"bag {bag}: its joints {joints} are not {robot.name}'s {list(robot.joint_names)}")
    # identified at the bag's own sample time (the arm's M does not depend on it), tuned for
    # the experiment's: a 400 Hz recording gives 1 kHz gains too
    found = identify(bag, ArmModel.from_robot(robot).model, joints)
    return from_identified(found, [limits[j] for j in joints], robot_name, exp,
                           f"bag {Path(bag).name} with {robot.name}'s kinematics", expected_delay)


def from_identified(found: Any, effort_limits: Sequence[float], robot_name: str, exp: Experiment,
                    source: str, expected_delay: float = 0.0) -> Tuned:
    """The gains from an arm's identified inertial parameters (bag/rigid_body.RigidBodyEstimate),
    by the rules from_model follows, with M the identified one at the postures of `exp`'s
    references; the friction found and the fit go into the comments."""
    refs = [factory.reference(exp.references[j]) for j in exp.joints]
    masses = [found.mass_matrix(q) for q in tuning.workspace(refs, float(exp.plant["duration"]) or 20.0)]
    if not all(np.all(np.linalg.eigvalsh(M) > 0.0) for M in masses):
        raise ValueError(f"{source}: the identified M(q) is not positive definite at every posture of the "
                         "references: the run did not excite what they need; excite longer, or over their range")
    estimates = tuning.from_masses(found.joints, effort_limits, masses, exp.sample_time, found.viscous,
                                   found.coulomb, source="bag")
    for est, rms, total in zip(estimates, found.fit_rms, found.torque_rms):
        est.notes.append(f"{found.rows} samples, {found.rank} base parameters identified; the fit leaves "
                         f"{rms:.3g} N m RMS of {total:.3g} N m")
    tuned = derive(robot_name, estimates, masses, source, expected_delay)
    _note_friction(tuned)
    return tuned


def from_estimate(found: Any, effort_limits: Sequence[float], robot_name: str, source: str,
                  expected_delay: float = 0.0) -> Tuned:
    """The gains from an estimate of the recorded samples (bag/estimate.BagEstimate), by the
    rules from_model follows; the friction found goes into the comments."""
    tuned = derive(robot_name, found.estimates(effort_limits), found.masses(),
                   f"{source} ({found.windows} windows)", expected_delay)
    _note_friction(tuned)
    return tuned


def _note_friction(tuned: Tuned) -> None:
    """The friction found, and how, in the neural file's comments."""
    for est in tuned.estimates:
        tuned.neural_comments[est.joint].append(
            f"estimated friction: viscous {est.viscous_friction:.3g} N m s/rad, Coulomb "
            f"{est.coulomb_friction:.3g} N m; {'; '.join(est.notes)}")
    return tuned


def _section(node: str, params: dict[str, Any], comments: Sequence[str]) -> str:
    body = yaml.safe_dump(params, default_flow_style=None, sort_keys=False, width=1000)
    lines = [f"{node}:", "  ros__parameters:", *(f"    # {c}" for c in comments)]
    lines += [f"    {line}" for line in body.rstrip("\n").split("\n")]
    return "\n".join(lines) + "\n"


def write_files(tuned: Tuned, out: Path) -> tuple[Path, Path]:
    """DIR/neural.yaml and DIR/pid.yaml, every choice explained in comments."""
    out.mkdir(parents=True, exist_ok=True)
    T = tuned.sample_time
    header = [f"# Written by `nbc tune` for {tuned.robot} from the {tuned.source}; T = {T} s.",
              "# docs/robots.md, \"Tuning\", gives the rules; each joint's lines say what they gave."]
    if tuned.expected_delay > 0.0:
        header.append(f"# For an arm whose torque acts {1e3 * tuned.expected_delay:.3g} ms after each sample instant "
                      "(--expected-delay; docs/robots.md, \"Gains for a delay\").")
    neural = "\n".join([
        *header,
        "# Neural block controller, eq. (18) with the EKF (4)-(6) and block control (19)-(25), one node",
        "# per joint. tanh(beta x) with beta = 0.001: near-linear, so the RHONN is a linear-in-state",
        "# model whose time-varying weights carry gravity, friction and the coupling.",
        "",
    ]) + "\n" + "".join(_section(controller_node(j), tuned.neural[j], tuned.neural_comments[j])
                        for j in tuned.neural)
    margin_db = 20.0 * math.log10(tuned.margin)
    pid_sections = []
    for est, w in zip(tuned.estimates, tuned.wn):
        comments = [f"J = M_ii = {est.inertia:.5g} kg m^2 (median over the workspace, {tuned.source}); "
                    f"wn = {w:.4g} rad/s: (s + wn)^3, kp = 3 J wn^2, ki = J wn^3, kd = 3 J wn",
                    f"derivative filter T/5, back-calculation anti-windup sqrt(3)/wn; tau_max = the effort limit"]
        pid_sections.append(_section(controller_node(est.joint), tuned.pid[est.joint], comments))
    pid = "\n".join([
        *header,
        "# Decentralized PID, pole placement (s + wn)^3 on each joint's inertia. Each wn is the largest",
        "# that keeps every gain doubled stable (6 dB gain margin) in the COUPLED sampled loop (the arm's",
        "# M(q) at the workspace's postures, zero-order hold, the PIDs' filtered derivative): first each",
        "# joint alone, then the common share the coupling allows, then each joint raised in turn.",
        *([f"# Each command acting {1e3 * tuned.expected_delay:.3g} ms after its sample instant in that loop."]
          if tuned.expected_delay > 0.0 else []),
        f"# Checked: the coupled loop goes unstable at {tuned.margin:.3g}x the gains ({margin_db:.1f} dB).",
        "",
    ]) + "\n" + "".join(pid_sections)
    if tuned.expected_delay > 0.0:
        from neural_block_control.app.tune_pid import delay_section

        neural, pid = neural + delay_section(tuned.expected_delay), pid + delay_section(tuned.expected_delay)
    neural_path, pid_path = out / "neural.yaml", out / "pid.yaml"
    neural_path.write_text(neural)
    pid_path.write_text(pid)
    return neural_path, pid_path


def _overrides(options: TuneOptions) -> list[str]:
    """The --set entries of the options, and the duration's."""
    return [*options.overrides, *([f"plant_sim.duration={options.duration!r}"] if options.duration else [])]


def check(options: TuneOptions, files: Sequence[Path], progress: Callable[[str], Any] | None = None
          ) -> dict[str, Any]:
    """Run the experiment in process with each written file; the figures and the verdicts."""
    from neural_block_control.app.feasibility import needs
    from neural_block_control.app.simulate import run_in_process

    overrides = [*_overrides(options),
                 *([f"plant_sim.actuation_delay={options.expected_delay!r}"] if options.expected_delay else [])]
    results: dict[str, Any] = {}
    feasible: dict[str, bool] = {}
    for path in files:
        exp = compose(options.experiment, str(path), plant=options.plant, scenarios=options.scenarios,
                      overrides=overrides)
        if not feasible:
            feasible = {n.joint: n.feasible for n in needs(exp)}
        _, metrics = run_in_process(exp, progress(path.stem) if progress else None)
        print(f"{path.stem}:")
        print(metrics_table(metrics))
        results[path.stem] = metrics
    verdicts: dict[str, Any] = {}
    # chatter the safety layer latched on counts too (its damping ends the saturation)
    latched = any(m.get("safety", {}).get("counts", {}).get("chatter", 0) for m in results.values())
    # and a run the safety layer ended for any reason (a joint run away, a divergence) is no pass
    ended = {name: m["safety"].get("reason", m["safety"].get("state", "?"))
             for name, m in results.items() if m.get("safety")}
    for joint in results[files[0].stem]["joints"]:
        row = {name: {"rms_tracking_error_rad": m["joints"][joint]["rms_tracking_error_rad"],
                      "saturated_fraction": m["joints"][joint]["saturated_fraction"]}
               for name, m in results.items()}
        row["feasible"] = feasible.get(joint, True)
        row["no_chattering"] = (all(v["saturated_fraction"] <= SATURATION_LIMIT
                                    for k, v in row.items() if isinstance(v, dict)) and not latched) \
            or not row["feasible"]
        row["safety_ended"] = ended
        if "neural" in row and "pid" in row:
            row["neural_over_pid"] = (row["neural"]["rms_tracking_error_rad"]
                                      / max(row["pid"]["rms_tracking_error_rad"], 1e-300))
        verdicts[joint] = row
    return {"metrics": results, "joints": verdicts}


def tune(options: TuneOptions, progress: Callable[[str], Any] | None = None) -> dict[str, Any]:
    """Derive, write, check; returns tune.json's document."""
    start = time.perf_counter()
    overrides = _overrides(options)
    delay = options.expected_delay
    if not (math.isfinite(delay) and 0.0 <= delay <= MAX_EXPECTED_DELAY_S):
        raise ValueError(f"nbc tune: --expected-delay {delay!r}: must be 0 .. {1e3 * MAX_EXPECTED_DELAY_S:.0f} ms "
                         "(seconds, from the sample instant to the torque acting)")
    if options.kinematics is not None and options.from_bag is None:
        raise ValueError("nbc tune: --kinematics goes with --from-bag (the bag the parameters are identified from)")
    if options.from_bag is not None:
        kinematics = None if options.kinematics is None else compose(
            options.experiment, "neural", plant=options.kinematics, overrides=overrides)
        tuned = from_bag(options.from_bag, robot_name=options.plant or options.kinematics or "the recorded arm",
                         kinematics=kinematics, expected_delay=delay)
    else:
        if options.plant is None:
            raise ValueError("nbc tune: give --plant (a robot of config/robots or a .yaml path) or --from-bag BAG")
        exp = compose(options.experiment, "neural", plant=options.plant, scenarios=options.scenarios,
                      overrides=overrides)
        tuned = from_model(exp, delay)
    files = write_files(tuned, options.out)
    document: dict[str, Any] = {"derived": tuned.summary(), "files": [str(f) for f in files],
                                "derive_wall_time_s": time.perf_counter() - start}
    print(summary_table(tuned))
    print(f"wrote {files[0]} and {files[1]} ({document['derive_wall_time_s']:.1f} s)")
    if options.check and options.plant is not None:
        document["check"] = check(options, files, progress)
        print(verdict_table(document["check"]))
    document["wall_time_s"] = time.perf_counter() - start
    write_json(options.out / "tune.json", document)
    return document


def summary_table(tuned: Tuned) -> str:
    T = tuned.sample_time
    width = max(10, *(len(e.joint) for e in tuned.estimates))
    rows = [f"{'joint':<{width}} {'b/T min':>9} {'b/T max':>9} {'w2`/T':>9} {'ekf2.q':>9} "
            f"{'J':>9} {'PID wn':>7} {'kp':>10}"]
    for e, w in zip(tuned.estimates, tuned.wn):
        rows.append(f"{e.joint:<{width}} {e.input_gain[0] / T:>9.4g} {e.input_gain[2] / T:>9.4g} "
                    f"{tuned.neural[e.joint]['w2_prime'] / T:>9.4g} {tuned.neural[e.joint]['ekf2']['q']:>9.4g} "
                    f"{e.inertia:>9.4g} {w:>7.1f} {tuned.pid[e.joint]['pid']['kp']:>10.4g}")
    rows.append(f"from the {tuned.source}; PID coupled-loop gain margin {20 * math.log10(tuned.margin):.1f} dB "
                f"(unstable at {tuned.margin:.3g}x)")
    return "\n".join(rows)


def verdict_table(result: dict[str, Any]) -> str:
    joints = result["joints"]
    width = max(10, *(len(j) for j in joints))
    rows = [f"{'joint':<{width}} {'neural RMS':>11} {'PID RMS':>11} {'ratio':>6} {'sat n/p (%)':>12}  verdict"]
    for joint, row in joints.items():
        n, p = row.get("neural", {}), row.get("pid", {})
        verdict = "ok" if row["no_chattering"] else "CHATTERS (saturated > 1 %)"
        if row.get("safety_ended"):
            verdict = "SAFETY ENDED " + "; ".join(f"{name}: {why}" for name, why in row["safety_ended"].items())
        if not row["feasible"]:
            verdict += " (reference infeasible)"
        rows.append(f"{joint:<{width}} {1e3 * n.get('rms_tracking_error_rad', math.nan):>9.4f}mr "
                    f"{1e3 * p.get('rms_tracking_error_rad', math.nan):>9.4f}mr {row.get('neural_over_pid', math.nan):>6.3f} "
                    f"{100 * n.get('saturated_fraction', 0):>5.2f}/{100 * p.get('saturated_fraction', 0):<5.2f}  {verdict}")
    return "\n".join(rows)
