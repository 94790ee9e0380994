"""The figures every run reports (docs/method.md, "Metrics"), computed the same way for in-process runs,
runs over ROS and reports made from bags."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np


@dataclass
class JointSeries:
    """One joint's sampled signals over a run (one entry per sample k)."""

    reference: np.ndarray             # x_d(k), rad
    position: np.ndarray              # measured plant position chi1(k), rad
    effort: np.ndarray                # commanded torque u(k), N m
    identification_error: np.ndarray  # chi1(k) - x1(k), rad (NaN for controllers without one)
    saturated: np.ndarray             # bool: |u_eq| > tau_max
    effort_limit: float


def _rms(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else math.nan


def _max_abs(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.max(np.abs(x))) if x.size else math.nan


def joint_metrics(series: JointSeries, time: np.ndarray, metrics_from: float) -> dict[str, float]:
    """Tracking error = reference - measured position; identification error = position -
    the identifier's prediction; both counted from `metrics_from` on. Peak effort over the
    whole run (the bound must hold from the first sample)."""
    window = time >= metrics_from - 1e-12
    tracking = (series.reference - series.position)[window]
    return {
        "rms_tracking_error_rad": _rms(tracking),
        "max_abs_tracking_error_rad": _max_abs(tracking),
        "rms_identification_error_rad": _rms(series.identification_error[window]),
        "max_abs_identification_error_rad": _max_abs(series.identification_error[window]),
        "peak_abs_effort_nm": _max_abs(series.effort),
        "effort_limit_nm": float(series.effort_limit),
        "saturated_fraction": float(np.mean(series.saturated[window])) if window.any() else math.nan,
    }


def latency_summary(latencies_s: Sequence[float]) -> dict[str, float]:
    values = np.asarray([v for v in latencies_s if math.isfinite(v)], dtype=float)
    if values.size == 0:
        return {"latency_p50_s": math.nan, "latency_p99_s": math.nan, "latency_max_s": math.nan}
    return {
        "latency_p50_s": float(np.percentile(values, 50)),
        "latency_p99_s": float(np.percentile(values, 99)),
        "latency_max_s": float(np.max(values)),
    }


def run_metrics(
    *,
    experiment: str,
    controller: str,
    mode: str,
    sample_time: float,
    time: np.ndarray,
    joints: Mapping[str, JointSeries],
    wall_time_s: float,
    metrics_from: float,
    timing: Mapping[str, Any] | None = None,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The metrics.json document."""
    steps = int(time.size)
    document: dict[str, Any] = {
        "experiment": experiment,
        "controller": controller,
        "mode": mode,
        "sample_time_s": float(sample_time),
        "steps": steps,
        "sim_time_s": float(steps * sample_time),
        "wall_time_s": float(wall_time_s),
        "metrics_from_s": float(metrics_from),
        "joints": {name: joint_metrics(s, time, metrics_from) for name, s in joints.items()},
    }
    if timing is not None:
        document["timing"] = dict(timing)
    if extra:
        document.update(extra)
    return document


def to_json_safe(value: Any) -> Any:
    """NaN and infinities as null: metrics.json stays strict JSON."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {k: to_json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_json_safe(v) for v in value]
    return value
