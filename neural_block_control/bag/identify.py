"""`nbc identify BAG --joint J`: the joint's RHONN + EKF identifier, eq. (18) with (4)-(6),
run offline on a bag's recorded samples (meant for bags recorded on the real arm).

Inputs per sample k, from /<J>/state: chi1 = position, chi2 = the measured velocity or the
backward difference of the position (the controller's `velocity_source`; a state without
velocity forces the difference), and the torque u(k) applied over [kT, (k+1)T): the state of
sample k+1 carries it in `effort` ("torque applied over the previous sample"), or the
command stamped k on /<J>/effort_command does (`effort_source`: auto prefers the state's,
which is what the actuator really applied, and falls back to the command).

Per sample, in the order the controller uses: train the EKF on e(k) = chi(k) - x(k), then
predict x(k+1) from chi(k) and u(k). A gap in the samples (a lost message) restarts the
prediction from the plant state (the weights are kept). The identifier's settings are the
controller's (config/controllers/neural.yaml, section <J>_controller, or --params-file),
with --set overrides, built by factory so that they are exactly the node's. Outputs: the
identification errors (RMS and max, from metrics_from on), the weights over time (JSON and
a PNG), and, when the bag also holds the controller's own online signals, the difference
between the offline and the online identification error (zero when the settings match).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from neural_block_control.bag import reader
from neural_block_control.bag.loader import infer_sample_time
from neural_block_control.core.metrics import to_json_safe
from neural_block_control.loop import codec
from neural_block_control.loop.stamps import period_ns, sample_index
from neural_block_control.loop.topics import joint_topic

MAX_JSON_POINTS = 2000
EFFORT_SOURCES = ("auto", "state", "command")


def controller_parameters(joint: str, params_file: Path | str | None = None,
                          overrides: Iterable[str] = ()) -> dict[str, Any]:
    """The joint controller's validated parameters: its section of the parameter file
    (default config/controllers/neural.yaml) plus `key=value` overrides (key: a parameter
    name such as ekf1.q, optionally prefixed by the node name)."""
    from neural_block_control.params import files as cfg
    from neural_block_control.params.schema import JOINT_CONTROLLER, validate

    node = f"{joint}_controller"
    path = Path(params_file) if params_file else cfg.config_dir() / "controllers" / "neural.yaml"
    layer = cfg.read_parameter_file(path)
    declared = [p.name for p in JOINT_CONTROLLER]
    values = cfg.for_node(layer, node, declared)
    values.setdefault("joint", joint)
    values.update(cfg.parse_overrides(overrides, node=node).get(node, {}))  # the one --set reader
    if values.get("controller_type", "neural") != "neural":
        values["controller_type"] = "neural"
    return validate("joint_controller", values, node=node)


@dataclass
class Samples:
    k: np.ndarray
    position: np.ndarray
    velocity: np.ndarray          # NaN when not measured
    applied: np.ndarray           # u(k) applied over sample k (NaN unknown)
    effort_source: str
    online: dict[str, np.ndarray]  # the controller's own signals, when recorded


def read_joints(bag: Path | str, joints: Sequence[str], sample_time: float | None = None
                ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every joint's samples of a run at the sample indices all of them have: T, k (sorted),
    then position, velocity (NaN: not measured) and the applied torque, (N, n) each. The bag
    is read once for all of them (a pass per joint was most of the time on a 6-joint arm)."""
    available = reader.channels(bag)
    rows = _read_rows(bag, [t for joint in joints for t in _joint_topics(bag, joint, available)])
    samples = []
    for joint in joints:
        s, sample_time = _samples(bag, joint, rows, sample_time, "auto")
        samples.append(s)
    assert sample_time is not None
    common = set(samples[0].k.tolist())
    for s in samples[1:]:
        common &= set(s.k.tolist())
    k = np.array(sorted(common), dtype=np.int64)

    def column(s: Samples, name: str) -> np.ndarray:
        index = {int(x): i for i, x in enumerate(s.k.tolist())}
        values = getattr(s, name)
        return np.array([values[index[int(x)]] for x in k])

    q, v, u = (np.column_stack([column(s, name) for s in samples]) for name in ("position", "velocity", "applied"))
    return sample_time, k, q, v, u


def read_samples(bag: Path | str, joint: str, sample_time: float | None = None,
                 effort_source: str = "auto") -> tuple[Samples, float]:
    """One joint's samples (Samples) and the sample time (the bag's, or inferred from the
    stamps when neither it nor `sample_time` is given)."""
    if effort_source not in EFFORT_SOURCES:
        raise ValueError(f"effort source {effort_source!r}: one of {', '.join(EFFORT_SOURCES)}")
    return _samples(bag, joint, _read_rows(bag, _joint_topics(bag, joint)), sample_time, effort_source)


def _topic_names(joint: str) -> tuple[str, str, str]:
    """The joint's state, command and controller-signal topics."""
    return joint_topic(joint, "state"), joint_topic(joint, "effort_command"), joint_topic(joint, "controller_signals")


def _joint_topics(bag: Path | str, joint: str, available: Iterable[str] | None = None) -> list[str]:
    """Those of the joint's topics (_topic_names) the bag has (`available`: its topics, read
    from it when not given; the state's is required)."""
    names = _topic_names(joint)
    available = set(reader.channels(bag) if available is None else available)
    if names[0] not in available:
        raise ValueError(f"bag {bag}: no {names[0]} (topics: {', '.join(sorted(available))})")
    return [t for t in names if t in available]


def _read_rows(bag: Path | str, topics: Sequence[str]) -> dict[str, list[Any]]:
    """The decoded JointState messages of `topics`, by topic, in one pass over the bag."""
    rows: dict[str, list[Any]] = {t: [] for t in topics}
    decoders = {t: codec.JointStateDecoder() for t in topics}
    for msg in reader.iter_messages(bag, topics=list(topics), log_time_order=False):
        try:
            rows[msg.topic].append(decoders[msg.topic](msg.data))
        except codec.CodecError:
            continue  # a malformed message is no sample; the gap is stepped across
    return rows


def _samples(bag: Path | str, joint: str, rows: Mapping[str, list[Any]], sample_time: float | None,
             effort_source: str) -> tuple[Samples, float]:
    """The joint's Samples from the decoded messages (_read_rows) of its topics."""
    state_t, command_t, signals_t = _topic_names(joint)
    states = rows[state_t]
    if sample_time is None:
        custom = reader.custom_data(bag)
        sample_time = float(custom["sample_time"]) if "sample_time" in custom else \
            infer_sample_time([s.stamp_ns for s in states])
    T_ns = period_ns(sample_time)

    def first(a: tuple[float, ...]) -> float:
        return float(a[0]) if a else math.nan

    by_k: dict[int, Any] = {}
    for s in states:
        by_k.setdefault(sample_index(s.stamp_ns, T_ns), s)
    k = np.array(sorted(by_k), dtype=np.int64)
    position = np.array([first(by_k[i].position) for i in k.tolist()])
    velocity = np.array([first(by_k[i].velocity) for i in k.tolist()])
    state_effort = {i: first(by_k[i].effort) for i in k.tolist()}
    from_state = np.array([state_effort.get(i + 1, math.nan) for i in k.tolist()])
    commands: dict[int, float] = {}
    for c in rows.get(command_t, []):
        commands.setdefault(sample_index(c.stamp_ns, T_ns), first(c.effort))
    from_command = np.array([commands.get(i, math.nan) for i in k.tolist()])
    if effort_source == "auto":
        effort_source = "state" if np.isfinite(from_state[:-1]).any() else "command"
    applied = from_state if effort_source == "state" else from_command
    if effort_source == "state" and k.size and not math.isfinite(applied[-1]):
        applied[-1] = from_command[-1]  # the last sample's torque only its command tells
    online: dict[str, np.ndarray] = {}
    if signals_t in rows and rows[signals_t]:
        sig_k = {}
        for s in rows[signals_t]:
            sig_k.setdefault(sample_index(s.stamp_ns, T_ns), s)
        names = rows[signals_t][0].name
        for c, name in enumerate(names):
            online[name] = np.array([float(sig_k[i].position[c]) if i in sig_k and len(sig_k[i].position) > c
                                     else math.nan for i in k.tolist()])
    return Samples(k, position, velocity, applied, effort_source, online), sample_time


def identify(samples: Samples, params: Mapping[str, Any], sample_time: float,
             metrics_from: float = 0.5) -> dict[str, Any]:
    """Run the identifier over the samples; returns the result document with the series."""
    from neural_block_control.params import factory

    controller = factory.joint_controller(dict(params, sample_time=sample_time), f"{params['joint']}_controller",
                                          guarded=False)  # it only identifies: no torque, no guards
    ident = controller.identifier
    velocity = controller.velocity
    source = velocity.source
    if source == "measured" and not np.isfinite(samples.velocity).any():
        from neural_block_control.core.velocity import VelocityEstimator

        velocity = VelocityEstimator("difference", sample_time)
        source = "difference (the states carry no velocity)"
    n = samples.k.size
    if n < 2:
        raise ValueError("fewer than two samples of the joint's state")
    x1 = np.full(n, np.nan)
    x2 = np.full(n, np.nan)
    chi2 = np.full(n, np.nan)
    e1 = np.full(n, np.nan)
    e2 = np.full(n, np.nan)
    w1 = np.full((n, len(ident.w1)), np.nan)
    w2 = np.full((n, len(ident.w2)), np.nan)
    gaps = 0
    previous_k: int | None = None   # None: (re)start from the plant state at the next sample
    for i in range(n):
        q = float(samples.position[i])
        dq = float(samples.velocity[i])
        k = int(samples.k[i])
        if previous_k is None or k != previous_k + 1:
            # start, or restart after a gap, from the plant state (the controller's reset)
            velocity.reset(q)
            v0 = dq if source == "measured" and math.isfinite(dq) else 0.0
            if i == 0:
                ident.reset(q, v0)
            else:
                gaps += 1
                ident.x1, ident.x2 = q, v0
                ident._H1 = ident._H2 = None  # no EKF step across the gap; weights kept
        c2 = velocity(q, dq)
        chi2[i] = c2
        x1[i], x2[i] = ident.x1, ident.x2
        e1[i], e2[i] = ident.train(q, c2)
        w1[i], w2[i] = ident.w1, ident.w2
        u = float(samples.applied[i])
        if math.isfinite(u) and math.isfinite(c2):
            ident.predict(q, c2, u)
            previous_k = k
        else:
            previous_k = None  # no prediction for k+1: restart there
    time = samples.k * sample_time
    window = time >= metrics_from - 1e-12

    def stats(e: np.ndarray) -> tuple[float, float]:
        v = e[window & np.isfinite(e)]
        return (float(np.sqrt(np.mean(v * v))), float(np.max(np.abs(v)))) if v.size else (math.nan, math.nan)

    rms1, max1 = stats(e1)
    rms2, max2 = stats(e2)
    result: dict[str, Any] = {
        "joint": params["joint"], "samples": int(n), "sample_time_s": sample_time,
        "metrics_from_s": metrics_from, "gaps": gaps, "effort_source": samples.effort_source,
        "velocity_source": source,
        "rms_identification_error_rad": rms1, "max_abs_identification_error_rad": max1,
        "rms_velocity_identification_error_rad_s": rms2, "max_abs_velocity_identification_error_rad_s": max2,
        "final_weights": {"w1": [float(v) for v in ident.w1], "w2": [float(v) for v in ident.w2]},
        "fixed_weights": {"w1_prime": ident.w1_prime, "w2_prime": ident.w2_prime},
        "ekf_rejected_samples": ident.rejected_samples,
    }
    online = samples.online.get("identification_error")
    if online is not None:
        both = window & np.isfinite(online) & np.isfinite(e1)
        result["max_abs_difference_to_online_identification_error_rad"] = \
            float(np.max(np.abs(e1[both] - online[both]))) if both.any() else math.nan
    result["_series"] = {"time": time, "position": samples.position, "x1": x1, "chi2": chi2, "x2": x2,
                         "e1": e1, "e2": e2, "w1": w1, "w2": w2}
    return result


def write_outputs(result: dict[str, Any], out: Path | str, bag: Path | str) -> list[Path]:
    """identification_<joint>.json (figures, weights over time decimated to <= 2000 points)
    and identification_<joint>.png."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    s = result.pop("_series")
    joint = result["joint"]
    step = max(1, int(math.ceil(s["time"].size / MAX_JSON_POINTS)))
    over_time = {"time_s": s["time"][::step].tolist()}
    for block in ("w1", "w2"):
        for c in range(s[block].shape[1]):
            over_time[f"{block}_{c}"] = s[block][::step, c].tolist()
    over_time["identification_error_rad"] = s["e1"][::step].tolist()
    document = {"bag": str(bag), **result, "weights_over_time": over_time}
    json_path = out / f"identification_{joint}.json"
    json_path.write_text(json.dumps(to_json_safe(document), indent=1, allow_nan=False) + "\n")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(7.0, 7.0), sharex=True)
    t = s["time"]
    axes[0].plot(t, s["position"], "--", label=r"plant $\chi_1$")
    axes[0].plot(t, s["x1"], "-.", label="neural $x_1$ (offline)")
    axes[0].set_ylabel("position (rad)")
    axes[0].legend(loc="lower right")
    axes[1].plot(t, s["e1"], label=r"$\chi_1 - x_1$")
    axes[1].set_ylabel("identification\nerror (rad)")
    axes[1].set_title(f"RMS {result['rms_identification_error_rad']:.3e} rad, max "
                      f"{result['max_abs_identification_error_rad']:.3e} rad (from {result['metrics_from_s']:g} s)",
                      fontsize=9)
    for block in ("w1", "w2"):
        for c in range(s[block].shape[1]):
            axes[2].plot(t, s[block][:, c], label=f"{block}_{c}")
    axes[2].set_ylabel("weights")
    axes[2].set_xlabel("time (s)")
    axes[2].legend(loc="upper right")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"Offline RHONN identification of {joint}: {Path(bag).name}")
    fig.subplots_adjust(left=0.14, right=0.97, top=0.92, bottom=0.08, hspace=0.3)
    png = out / f"identification_{joint}.png"
    fig.savefig(png, dpi=100)
    plt.close(fig)
    return [json_path, png]
