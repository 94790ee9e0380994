"""What runs write: metrics.json (strict JSON, NaN as null) and the short table of a run's
figures that every command prints."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from neural_block_control.app.cpu import describe
from neural_block_control.core.metrics import to_json_safe
from neural_block_control.loop.safety import ARMED, DISARMED


def write_json(path: Path, document: Any) -> None:
    path.write_text(json.dumps(to_json_safe(document), indent=2, allow_nan=False) + "\n")


def metrics_table(metrics: dict[str, Any]) -> str:
    """A short fixed-width table of the per-joint figures (mrad, N m, %)."""
    width = max(10, *(len(j) for j in metrics["joints"]))
    rows = [f"{'joint':<{width}} {'RMS track':>10} {'max track':>10} {'RMS ident':>10} "
            f"{'peak |tau|':>10} {'limit':>7} {'saturated':>9}",
            f"{'':<{width}} {'(mrad)':>10} {'(mrad)':>10} {'(mrad)':>10} {'(N m)':>10} {'(N m)':>7} {'(%)':>9}"]
    for joint, m in metrics["joints"].items():
        ident = m["rms_identification_error_rad"]
        ident_text = "-" if ident != ident else f"{1e3 * ident:.4f}"
        rows.append(f"{joint:<{width}} {1e3 * m['rms_tracking_error_rad']:>10.4f} "
                    f"{1e3 * m['max_abs_tracking_error_rad']:>10.4f} {ident_text:>10} "
                    f"{m['peak_abs_effort_nm']:>10.2f} {m['effort_limit_nm']:>7.1f} "
                    f"{100 * m['saturated_fraction']:>9.2f}")
    speed = metrics["sim_time_s"] / max(metrics["wall_time_s"], 1e-9)
    rows.append(f"{metrics['steps']} steps, {metrics['sim_time_s']:.2f} s simulated in "
                f"{metrics['wall_time_s']:.2f} s wall ({speed:.3g}x real time), mode {metrics['mode']}")
    safety = metrics.get("safety")
    if safety:   # the safety layer left active, or (in process) acted otherwise
        line = f"safety layer: {safety['state']} at the end"
        events = safety.get("events", [])
        never = safety.get("left_active_at_s") is None and safety.get("active_from_s") is None
        # armed and disarmed again without going active: the line that says why
        disarmed = next((e for e in events if "safety: armed -> disarmed" in e), "") if never else ""
        again = safety.get("disarmed_while_armed_at_s")
        if never:
            if safety["state"] == DISARMED and (disarmed or again is not None):
                line += (", never active: nothing was tracked (armed, then disarmed again"
                         + (f" at {again:.4g} s" if again is not None else "")
                         + ("" if disarmed else ": the bridge's log says why") + ")")
            elif safety["state"] == DISARMED:
                line += ", never active: nothing was tracked (a bridge that starts disarmed waits for ~/arm)"
            elif safety["state"] == ARMED:
                line += (", never active: nothing was tracked (armed, a bridge goes active on the first valid "
                         "command of every joint; see the refusals below and the nodes' logs)")
        if safety.get("active_from_s") is not None:
            line += (f", armed at {safety['active_from_s']:.4g} s (the figures count from "
                     f"{metrics['metrics_from_s']:.4g} s)")
        if safety.get("left_active_at_s") is not None:
            line += f", left active at {safety['left_active_at_s']:.4g} s"
        counts = ", ".join(f"{key} {value}" for key, value in safety.get("counts", {}).items())
        left = next((e for e in events if "safety: active -> " in e), disarmed)
        rows.append(line + (f"; {counts}" if counts else "") + (f"\n  {left}" if left else ""))
    stops = metrics.get("end_stops")
    if stops:   # the simulated arm reached a joint's end stop (sim_plant/plant.py)
        rows.append("end stops struck (a real arm would strike its hard stops): " + ", ".join(
            f"{joint} {n}" for joint, n in stops["strikes"].items()) + f", the first at {stops['first_at_s']:.4g} s"
            + "".join(f"\n  {event}" for event in stops.get("events", [])[:1]))
    if metrics.get("cpu"):   # nbc run: the CPU its processes took (app/cpu.py)
        wall = metrics["wall_time_s"] / metrics["steps"] if metrics["steps"] else None
        rows.append(describe(metrics["cpu"], metrics["sample_time_s"], metrics["mode"], wall))
    refusals = metrics.get("refusals")
    if refusals:   # the controllers' guards (docs/robustness.md), worst joint first
        worst = sorted(refusals.items(), key=lambda item: -sum(item[1].values()))
        rows.append("samples refused by the controllers: " + "; ".join(
            f"{joint} " + ", ".join(f"{name} {n}" for name, n in sorted(reasons.items(), key=lambda r: -r[1]))
            for joint, reasons in worst))
    return "\n".join(rows)
