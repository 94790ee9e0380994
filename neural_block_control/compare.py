"""`nbc compare`: the three controllers on the four scenarios, with the gains of config/
unchanged between scenarios, as one table (compare.md) and one document (compare.json)."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Sequence

from neural_block_control.cli import Progress, write_json
from neural_block_control.experiment import compose, run_in_process


def compare(experiment: str, out: Path, *, controllers: Sequence[str], scenarios: Sequence[str],
            plant: str | None = None, overrides: Sequence[str] = ()) -> dict[str, Any]:
    # compose everything first: a bad file stops the comparison before the first run
    plans = [(s, c, compose(experiment, c, plant=plant, scenarios=[s], overrides=overrides))
             for s in scenarios for c in controllers]
    out.mkdir(parents=True, exist_ok=True)
    results: dict[str, dict[str, Any]] = {}
    for i, (scenario, controller, exp) in enumerate(plans, 1):
        _, metrics = run_in_process(exp, Progress(f"[{i}/{len(plans)}] {scenario}/{controller}"))
        results.setdefault(scenario, {})[controller] = metrics
    document = {"experiment": experiment, "scenarios": list(scenarios), "controllers": list(controllers),
                "results": results}
    write_json(out / "compare.json", document)
    (out / "compare.md").write_text(markdown(document))
    print(markdown(document))
    print(f"wrote {out / 'compare.md'} and {out / 'compare.json'}")
    return document


def markdown(document: dict[str, Any]) -> str:
    lines = [f"# Comparison: experiment `{document['experiment']}`, gains unchanged across scenarios", "",
             "| scenario | controller | joint | RMS track (mrad) | max track (mrad) | peak tau (N m) | saturated (%) |",
             "|---|---|---|---:|---:|---:|---:|"]
    for scenario in document["scenarios"]:
        for controller in document["controllers"]:
            m = document["results"][scenario][controller]
            for joint, j in m["joints"].items():
                lines.append(f"| {scenario} | {controller} | {joint} | {1e3 * j['rms_tracking_error_rad']:.4f} | "
                             f"{1e3 * j['max_abs_tracking_error_rad']:.4f} | {j['peak_abs_effort_nm']:.2f} | "
                             f"{100 * j['saturated_fraction']:.2f} |")
    lines += ["", "Ratio neural / PID of the RMS tracking error (below 1: neural better):", "",
              "| scenario | " + " | ".join(_joints(document)) + " |",
              "|---|" + "---:|" * len(_joints(document))]
    if {"neural", "pid"} <= set(document["controllers"]):
        for scenario in document["scenarios"]:
            n = document["results"][scenario]["neural"]["joints"]
            p = document["results"][scenario]["pid"]["joints"]
            ratios = [n[j]["rms_tracking_error_rad"] / p[j]["rms_tracking_error_rad"] for j in _joints(document)]
            lines.append(f"| {scenario} | " + " | ".join(f"{r:.3f}" for r in ratios) + " |")
    return "\n".join(lines) + "\n"


def _joints(document: dict[str, Any]) -> list[str]:
    first = document["results"][document["scenarios"][0]][document["controllers"][0]]
    return list(first["joints"])
