"""`nbc compare`: the three controllers on the four scenarios, with the gains of config/
unchanged between scenarios, as one table (compare.md) and one document (compare.json)."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Sequence

from neural_block_control.app.output import write_json
from neural_block_control.app.progress import Progress
from neural_block_control.app.simulate import run_in_process
from neural_block_control.params.experiment import compose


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
    """One table per joint (scenarios x controllers: RMS / max tracking error, saturation),
    then the neural / PID ratio the targets are stated in."""
    results, controllers = document["results"], document["controllers"]
    lines = [f"# Comparison: experiment `{document['experiment']}`, gains unchanged across scenarios", "",
             "Tracking error from metrics_from on, RMS / max in mrad; `sat` = saturated fraction "
             "of the samples (shown when not zero); peak |tau| in N m.", ""]
    for joint in _joints(document):
        lines += [f"## {joint}", "", "| scenario | " + " | ".join(controllers) + " |",
                  "|---|" + "---:|" * len(controllers)]
        for scenario in document["scenarios"]:
            cells = []
            for controller in controllers:
                j = results[scenario][controller]["joints"][joint]
                cell = (f"{1e3 * j['rms_tracking_error_rad']:.4f} / {1e3 * j['max_abs_tracking_error_rad']:.3f}"
                        f" ({j['peak_abs_effort_nm']:.1f} N m)")
                if j["saturated_fraction"] > 0:
                    cell += f" sat {100 * j['saturated_fraction']:.2f} %"
                cells.append(cell)
            lines.append(f"| {scenario} | " + " | ".join(cells) + " |")
        lines.append("")
    if {"neural", "pid"} <= set(controllers):
        lines += ["Ratio of RMS tracking errors, neural / PID (below 1: neural better):", "",
                  "| scenario | " + " | ".join(_joints(document)) + " |",
                  "|---|" + "---:|" * len(_joints(document))]
        for scenario in document["scenarios"]:
            n = results[scenario]["neural"]["joints"]
            p = results[scenario]["pid"]["joints"]
            ratios = [n[j]["rms_tracking_error_rad"] / p[j]["rms_tracking_error_rad"] for j in _joints(document)]
            lines.append(f"| {scenario} | " + " | ".join(f"{r:.3f}" for r in ratios) + " |")
    return "\n".join(lines) + "\n"


def _joints(document: dict[str, Any]) -> list[str]:
    first = document["results"][document["scenarios"][0]][document["controllers"][0]]
    return list(first["joints"])
