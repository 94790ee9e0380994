"""`nbc faults`: the paper experiment in one process with faults injected into one joint's
controller input (a glitch, a NaN stretch, data that do not respond to the effort, a
restart, ...), each run with the controllers' guards and without them (finiteness only, as
the first release had). Writes faults.md (the table of docs/robustness.md) and faults.json.

    nbc faults --out results/faults [--only glitch_100rad] [--set elbow_controller.recovery.ramp_time=0.05]

Every fault hits the elbow (tau_max 15 N m, the joint the first probe found driven to its
limit) at t = 5 s unless its description says otherwise; figures are of the elbow.
"""
from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from neural_block_control.core.controllers import JointController
from neural_block_control.core.guards import LATCHED, GuardSettings
from neural_block_control.params import factory
from neural_block_control.params.experiment import Experiment, compose, controller_node

JOINT = 1            # the elbow
START = 5.0          # s, when a fault begins
WINDOW = 2.0         # s after a fault that the figures look at
#: the tracking error has "returned" when it stays this close to the fault-free run's
RETURN_TOLERANCE = 1.0e-4   # rad (0.1 mrad; the fault-free elbow's RMS is 0.058 mrad)
#: after a long fault: when the tracking error stays below this
SETTLED = 1.0e-3            # rad (the fault-free elbow's largest error is 0.64 mrad)

StateFault = Callable[[int, float, float], "tuple[float, float] | None"]
ReferenceFault = Callable[[int, list], "list | None"]


@dataclass
class Trace:
    """Per sample k of the run, for every joint (columns): what the plant and the controllers did."""

    T: float
    position: np.ndarray      # measured by the plant (what a good sensor would report)
    reference: np.ndarray
    effort: np.ndarray        # sent
    refused: np.ndarray
    divergence: np.ndarray    # the cause code of a divergence flag (0 none)
    reason: np.ndarray        # the refusal code (0 accepted)
    weight_max: np.ndarray    # max |w| of the neural identifier
    p2_max: np.ndarray        # largest variance of block 2's EKF
    tau_max: list[float]

    @property
    def error(self) -> np.ndarray:
        return self.reference - self.position

    def at_limit(self, joint: int = JOINT) -> np.ndarray:
        return np.abs(self.effort[:, joint]) >= self.tau_max[joint] - 1e-9


@dataclass
class Loop:
    """The paper experiment's closed loop (as app.simulate runs it) with hooks for faults on
    one joint: what its controller sees, whether it runs, when it is restarted."""

    exp: Experiment
    guarded: bool = True

    def controller(self, joint: str) -> JointController:
        c = factory.joint_controller(self.exp.controllers[joint], controller_node(joint))
        if not self.guarded:
            c.configure_guards(GuardSettings(), self.exp.sample_time)
        return c

    def run(self, steps: int, *, state: StateFault | None = None, reference: ReferenceFault | None = None,
            off: Callable[[int], bool] | None = None, restart_at: int | None = None,
            joint: int = JOINT) -> Trace:
        exp = self.exp
        T, joints = exp.sample_time, exp.joints
        _, plant = factory.plant(exp.plant)
        refs = [factory.reference(exp.references[j]) for j in joints]
        ctrls = [self.controller(j) for j in joints]
        q0 = plant.measured_position()
        for i, c in enumerate(ctrls):
            c.reset(float(q0[i]), float(plant.dq[i]))
        n = len(joints)
        rows: dict[str, list] = {key: [] for key in ("position", "reference", "effort", "refused",
                                                     "divergence", "reason", "weight_max", "p2_max")}
        applied = [0.0] * n
        for k in range(steps):
            q, dq = plant.measured()
            tau, refused, flags, reasons, wmax, p2 = [], [], [], [], [], []
            for i, c in enumerate(ctrls):
                preview = refs[i].preview(k, T, c.preview_points)
                qi, dqi = q[i], dq[i]
                if i == joint:
                    if restart_at is not None and k == restart_at:
                        c = ctrls[i] = self.controller(joints[i])
                        c.reset(qi, dqi)
                    if state is not None:
                        replaced = state(k, qi, dqi)
                        if replaced is not None:
                            qi, dqi = replaced
                    if reference is not None:
                        preview = reference(k, preview) or preview
                    if off is not None and off(k):   # no controller: the drive holds zero torque
                        tau.append(0.0)
                        refused.append(True)
                        flags.append(0)
                        reasons.append(0)
                        wmax.append(math.nan)
                        p2.append(math.nan)
                        continue
                command = c.step(qi, dqi, preview, applied[i], k)
                tau.append(command.effort)
                refused.append(command.refused)
                ident = getattr(c, "identifier", None)
                names = c.signal_names
                flags.append(int(command.signals[names.index("divergence")]) if ident else 0)
                reasons.append(int(command.signals[names.index("guard_reason")]))
                wmax.append(max(abs(w) for w in ident.w1 + ident.w2) if ident else math.nan)
                p2.append(ident.ekf2.max_variance() if ident else math.nan)
            rows["position"].append(q)
            rows["reference"].append([refs[i].preview(k, T, 1)[0] for i in range(n)])
            rows["effort"].append(tau)
            rows["refused"].append(refused)
            rows["divergence"].append(flags)
            rows["reason"].append(reasons)
            rows["weight_max"].append(wmax)
            rows["p2_max"].append(p2)
            applied = plant.step(tau).tolist()
        arrays = {key: np.array(value, dtype=float) for key, value in rows.items()}
        return Trace(T=T, tau_max=[c.tau_max for c in ctrls], **arrays)


# ------------------------------------------------------------------------------ figures
def _returned_after(error: np.ndarray, clean: np.ndarray, start: int, tolerance: float, T: float) -> float:
    """Seconds from `start` until |error - clean| stays within tolerance (to the window's end)."""
    off = np.abs(error[start:] - clean[start:]) > tolerance
    if not off.any():
        return 0.0
    last = int(np.nonzero(off)[0][-1])
    return math.inf if last == off.size - 1 else (last + 1) * T


def _first(mask: np.ndarray, T: float) -> float:
    """Seconds until the first True (counting the sample itself), NaN if none."""
    hits = np.nonzero(mask)[0]
    return math.nan if hits.size == 0 else float(hits[0] + 1) * T


def _first_flag(trace: Trace, start: int) -> float:
    return _first(trace.divergence[start:, JOINT] > 0, trace.T)


def _window(trace: Trace, a: int, b: int) -> dict[str, float]:
    e = trace.error[a:b, JOINT]
    u = trace.effort[max(a - 1, 0):b, JOINT]
    return {"at_limit": int(trace.at_limit()[a:b].sum()),
            "max_error_mrad": 1e3 * float(np.nanmax(np.abs(e))),
            "max_step_nm": float(np.max(np.abs(np.diff(u)))) if u.size > 1 else 0.0}


@dataclass
class Fault:
    name: str
    what: str
    run: Callable[["Probe"], dict[str, Any]]
    #: the target it is held to (docs/robustness.md)
    target: str = ""


@dataclass
class Probe:
    """One configuration (guarded or not) of the paper experiment, and its fault-free run."""

    exp: Experiment
    guarded: bool
    _clean: Trace | None = field(default=None, init=False)

    @property
    def T(self) -> float:
        return self.exp.sample_time

    @property
    def k0(self) -> int:
        return int(round(START / self.T))

    def loop(self) -> Loop:
        return Loop(self.exp, self.guarded)

    def steps(self, fault_samples: int) -> int:
        return min(self.exp.steps, self.k0 + fault_samples + int(round(WINDOW / self.T)) + 1)

    def clean(self) -> Trace:
        if self._clean is None:
            self._clean = self.loop().run(self.exp.steps)
        return self._clean

    def after(self, trace: Trace, first: int, last: int) -> dict[str, Any]:
        """Figures of a fault on samples first..last-1: the window from `first` to 2 s after `last`."""
        clean = self.clean()
        end = min(last + int(round(WINDOW / self.T)), trace.effort.shape[0])
        faulty, ok = _window(trace, first, end), _window(clean, first, end)
        back = _returned_after(trace.error[:end, JOINT], clean.error[:end, JOINT], last, RETURN_TOLERANCE, self.T)
        zero = np.zeros(end)
        settled = _returned_after(trace.error[:end, JOINT], zero, last, SETTLED, self.T)
        return {"at_limit": faulty["at_limit"], "at_limit_fault_free": ok["at_limit"],
                "excursion_mrad": 1e3 * float(np.max(np.abs(trace.position[first:end, JOINT]
                                                            - clean.position[first:end, JOINT]))),
                "max_error_mrad": faulty["max_error_mrad"], "max_step_nm": faulty["max_step_nm"],
                "max_step_fault_free_nm": ok["max_step_nm"],
                "returned_ms": 1e3 * back, "settled_ms": 1e3 * settled,
                "weight_max": float(np.nanmax(trace.weight_max[first:end, JOINT])),
                "refused": int(trace.refused[first:end, JOINT].sum()),
                "resets": int((trace.divergence[first:end, JOINT] > 0).sum()),
                "latched_s": _first(trace.reason[first:end, JOINT] == LATCHED, self.T)}


def _single(name: str, what: str, replace: Callable[[float, float], tuple[float, float]],
            target: str = "") -> Fault:
    def run(probe: Probe) -> dict[str, Any]:
        k0 = probe.k0
        trace = probe.loop().run(probe.steps(1), state=lambda k, q, dq: replace(q, dq) if k == k0 else None)
        return probe.after(trace, k0, k0 + 1)
    return Fault(name, what, run, target)


def _nan_stretch(probe: Probe) -> dict[str, Any]:
    k0, n = probe.k0, 500
    trace = probe.loop().run(probe.steps(n), state=lambda k, q, dq: (math.nan, math.nan) if k0 <= k < k0 + n else None)
    figures = probe.after(trace, k0, k0 + n)
    figures["drift_mrad"] = 1e3 * float(np.max(np.abs(trace.position[k0:k0 + n + 1, JOINT] - trace.position[k0, JOINT])))
    figures["error_after_mrad"] = 1e3 * float(abs(trace.error[k0 + n, JOINT]))
    figures |= {f"{key}_after": value for key, value in _window(trace, k0 + n, k0 + n + int(1 / probe.T)).items()}
    return figures


def _restart(probe: Probe) -> dict[str, Any]:
    """The elbow's controller stops for 1.5 s (the drive holds zero torque), then a new one
    starts from the state it finds."""
    k0, n = probe.k0, 600
    trace = probe.loop().run(probe.steps(n), off=lambda k: k0 <= k < k0 + n, restart_at=k0 + n)
    figures = probe.after(trace, k0, k0 + n)
    figures["error_at_restart_mrad"] = 1e3 * float(abs(trace.error[k0 + n, JOINT]))
    figures |= {f"{key}_after": value for key, value in _window(trace, k0 + n, k0 + n + int(1 / probe.T)).items()}
    return figures


def _nan_reference(probe: Probe) -> dict[str, Any]:
    k0, n = probe.k0, 100
    trace = probe.loop().run(probe.steps(n), reference=lambda k, p: [math.nan] * 3 if k0 <= k < k0 + n else None)
    figures = probe.after(trace, k0, k0 + n)
    figures["first_command_nm"] = float(trace.effort[k0 + n, JOINT])
    figures["command_before_nm"] = float(trace.effort[k0 - 1, JOINT])
    return figures


def _jumps(probe: Probe) -> dict[str, Any]:
    """200 samples of +-1e150 rad, then 500 good ones."""
    k0, n = probe.k0, 200
    trace = probe.loop().run(probe.steps(n), state=lambda k, q, dq: ((-1.0) ** k * 1e150, dq) if k0 <= k < k0 + n else None)
    figures = probe.after(trace, k0, k0 + n)
    figures["at_limit_of_next_500"] = int(trace.at_limit()[k0 + n:k0 + n + 500].sum())
    return figures


def _unresponsive(source: str, duration: float) -> Callable[[Probe], dict[str, Any]]:
    """The elbow's controller sees states that do not respond to its torque, from t = 0 for
    `duration`: `rest` (at rest at exactly q = 0, a frozen encoder), `swinging` (the arm of an
    actuator whose power is cut, released at q = (0.5, 1.0) rad)."""
    def run(probe: Probe) -> dict[str, Any]:
        exp = probe.exp
        T = exp.sample_time
        steps = int(round(duration / T))
        joint = exp.joints[JOINT]
        loop = probe.loop()
        c = loop.controller(joint)
        ref = factory.reference(exp.references[joint])
        if source == "rest":
            def states(k: int) -> tuple[float, float]:
                return 0.0, 0.0
        else:
            _, free = factory.plant(exp.plant)
            free.reset([0.5, 1.0], [0.0, 0.0])

            def states(k: int) -> tuple[float, float]:
                q, dq = free.measured()
                free.step([0.0, 0.0])
                return q[JOINT], dq[JOINT]
        at_limit = flags = 0
        first = latched = math.nan
        p2 = []
        w = []
        for k in range(steps):
            q, dq = states(k)
            command = c.step(q, dq, ref.preview(k, T), math.nan, k)
            at_limit += abs(command.effort) >= c.tau_max - 1e-9
            flag = command.signal_dict(c.signal_names).get("divergence", 0.0)
            if flag:
                flags += 1
                first = first if first == first else (k + 1) * T
            if c.latched and latched != latched:
                latched = (k + 1) * T
            ident = c.identifier  # type: ignore[attr-defined]
            if k % 100 == 0 or k == steps - 1:
                p2.append(ident.ekf2.max_variance())
                w.append(max(abs(x) for x in ident.w1 + ident.w2))
        return {"samples": steps, "at_limit_fraction": at_limit / steps, "resets": flags,
                "first_flag_s": first, "latched_s": latched, "p2_max_end": p2[-1], "p2_max": max(p2), "weight_max": max(w)}
    return run


def _covariance_at_rest(probe: Probe) -> dict[str, Any]:
    """At rest at exactly q = 0 with the reference at rest too, 2000 s: nothing saturates,
    nothing is flagged, the regressor of block 2 is zero and P grows by q a sample."""
    exp = probe.exp
    joint = exp.joints[JOINT]
    c = probe.loop().controller(joint)
    c.reset(0.0, 0.0)
    steps = int(round(2000.0 / exp.sample_time))
    ident = c.identifier  # type: ignore[attr-defined]
    grown = []
    for k in range(steps):
        c.step(0.0, 0.0, (0.0, 0.0, 0.0), 0.0, k)
        if k in (steps // 4 - 1, steps - 1):
            grown.append(ident.ekf2.max_variance())
    return {"samples": steps, "p2_500s": grown[0], "p2_2000s": grown[1], "resets": c.divergence_resets,
            "refused": c.refused}


def _wrong_velocity_sign(probe: Probe) -> dict[str, Any]:
    """The measured velocity with the wrong sign from t = 5 s for 2 s: plausible, inconsistent."""
    k0, n = probe.k0, 800
    trace = probe.loop().run(probe.steps(n), state=lambda k, q, dq: (q, -dq) if k0 <= k < k0 + n else None)
    figures = probe.after(trace, k0, k0 + n)
    figures["first_flag_s"] = _first_flag(trace, k0)
    return figures


FAULTS: tuple[Fault, ...] = (
    _single("glitch_100rad", "one state at q = 100 rad", lambda q, dq: (100.0, dq),
            "no sample at the limit because of it; tracking error back within 20 ms"),
    _single("glitch_velocity", "one state at dq = 1e4 rad/s", lambda q, dq: (q, 1.0e4)),
    _single("glitch_1e300", "one state at q = 1e300 rad", lambda q, dq: (1.0e300, dq)),
    Fault("jumps_1e150", "200 states jumping between +-1e150 rad, then good data", _jumps),
    Fault("nan_stretch", "500 NaN states (1.25 s of zero torque under gravity)", _nan_stretch),
    Fault("restart", "the controller stops for 1.5 s (zero torque), a new one starts", _restart),
    Fault("nan_reference", "100 NaN reference windows", _nan_reference),
    Fault("wrong_velocity_sign", "the measured velocity with the wrong sign for 2 s", _wrong_velocity_sign),
    Fault("at_rest", "500 s of states at rest at exactly q = 0 while the reference moves",
          _unresponsive("rest", 500.0), "flagged and reset within 1 s"),
    Fault("swinging", "60 s of states of an arm whose actuator is cut (a swinging pendulum)",
          _unresponsive("swinging", 60.0), "flagged and reset within 1 s"),
    Fault("covariance_at_rest", "2000 s at rest at exactly q = 0, the reference at rest too",
          _covariance_at_rest, "block 2's P bounded"),
)


def probe(only: Sequence[str] = (), overrides: Sequence[str] = (), guarded: Sequence[bool] = (False, True)
          ) -> dict[str, Any]:
    """Every fault (or those named), without and with the guards."""
    faults = [f for f in FAULTS if not only or f.name in only]
    unknown = set(only) - {f.name for f in FAULTS}
    if unknown:
        raise ValueError(f"unknown fault(s) {sorted(unknown)}; known: {[f.name for f in FAULTS]}")
    exp = compose("paper", "neural", overrides=overrides)
    probes = {g: Probe(exp, g) for g in guarded}
    results: dict[str, Any] = {}
    for fault in faults:
        results[fault.name] = {"what": fault.what, "target": fault.target}
        for g, p in probes.items():
            results[fault.name]["guarded" if g else "unguarded"] = fault.run(p)
    return {"experiment": "paper", "controller": "neural", "joint": exp.joints[JOINT],
            "overrides": list(overrides), "faults": results}


def _ms(x: float) -> str:
    return "never" if x == math.inf else f"{x:.0f} ms"


def _flags(r: dict[str, Any]) -> str:
    if r["resets"] == 0:
        return "no flag"
    text = f"first flag after {r['first_flag_s']:.3f} s, {r['resets']} resets"
    if r.get("latched_s", math.nan) == r.get("latched_s"):
        text += f", latched after {r['latched_s']:.2f} s"
    return text


def _cell(name: str, r: dict[str, Any]) -> str:
    """The figures of one run of a fault, as one table cell."""
    if name == "covariance_at_rest":
        return (f"P2 max {r['p2_500s']:.3g} after 500 s, {r['p2_2000s']:.3g} after 2000 s; "
                f"{r['resets']} resets, {r['refused']} refused")
    if "at_limit_fraction" in r:
        return (f"{100 * r['at_limit_fraction']:.1f} % of {r['samples']} samples at the limit; {_flags(r)}; "
                f"P2 max {r['p2_max']:.3g}, |w| max {r['weight_max']:.3g}")
    then = (f"then {r.get('at_limit_after')} at the limit in 1 s, largest step {r.get('max_step_nm_after', 0):.3g} "
            f"N m, error below 1 mrad after {_ms(r['settled_ms'])}")
    if name == "nan_stretch":
        return (f"the joint drifts {r['drift_mrad']:.0f} mrad ({r['error_after_mrad']:.0f} mrad from its "
                f"reference); {then}")
    if name == "restart":
        return f"error {r['error_at_restart_mrad']:.0f} mrad at the restart; {then}"
    if name == "nan_reference":
        return (f"first command {r['first_command_nm']:.3g} N m (before: {r['command_before_nm']:.3g}); "
                f"{r['at_limit']} at the limit; largest step {r['max_step_nm']:.3g} N m, error below 1 mrad "
                f"after {_ms(r['settled_ms'])}")
    if name == "jumps_1e150":
        return (f"|w| up to {r['weight_max']:.3g}; {r['at_limit_of_next_500']} of the next 500 good samples "
                f"at the limit")
    if name == "wrong_velocity_sign":
        return (f"{r['at_limit']} at the limit (fault-free: {r['at_limit_fault_free']}); {_flags(r)}; "
                f"excursion {r['excursion_mrad']:.3g} mrad")
    text = (f"{r['at_limit']} at the limit (fault-free: {r['at_limit_fault_free']}), excursion "
            f"{r['excursion_mrad']:.3g} mrad, largest torque step {r['max_step_nm']:.3g} N m, "
            f"error back within 0.1 mrad after {_ms(r['returned_ms'])}")
    if name == "glitch_1e300":
        text += f"; |w| up to {r['weight_max']:.3g}"
    return text


def markdown(document: dict[str, Any]) -> str:
    lines = ["| fault (elbow) | without the guards | with the guards |", "|---|---|---|"]
    for name, r in document["faults"].items():
        cells = [_cell(name, r[k]) if k in r else "" for k in ("unguarded", "guarded")]
        lines.append(f"| {r['what']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def cmd_faults(args: argparse.Namespace) -> int:
    document = probe(args.only, args.overrides)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "faults.json").write_text(json.dumps(document, indent=1, default=float))
    (args.out / "faults.md").write_text(markdown(document))
    print(markdown(document))
    print(f"wrote {args.out / 'faults.md'} and {args.out / 'faults.json'}")
    return 0


def add_command(sub: Any) -> None:
    parser = sub.add_parser("faults", help="inject faults into the paper experiment, with and without the guards")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--only", nargs="+", default=[], help=f"faults to run (default all: {', '.join(f.name for f in FAULTS)})")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="NODE.PARAM=VALUE",
                        help="override one parameter, e.g. elbow_controller.recovery.ramp_time=0.05")
    parser.set_defaults(func=cmd_faults)
