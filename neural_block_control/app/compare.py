"""`nbc compare`: the controllers on the scenarios, with the gains of config/ unchanged between
scenarios, as one table (compare.md) and one document (compare.json).

With `delays` (plant_sim.actuation_delay, s) every run is repeated at each delay, and the
table and a figure (delay.png) show tracking and saturation against the delay. A controller
named `FILE@delay` is FILE adapted to each delay: a PID file retuned by its rule with the delay
in the loop model (app/tune_pid.py), a neural file with expected_delay set to the delay
(docs/delay.md, "Comparing under delay").
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

from neural_block_control.app.output import write_json
from neural_block_control.app.progress import Progress
from neural_block_control.app.simulate import run_in_process
from neural_block_control.params.experiment import RUNNER_NODE, Experiment, compose, controller_node

#: the suffix of a controller adapted to each swept delay
PER_DELAY = "@delay"


def compare(experiment: str, out: Path, *, controllers: Sequence[str], scenarios: Sequence[str],
            plant: str | None = None, overrides: Sequence[str] = (),
            delays: Sequence[float] | None = None) -> dict[str, Any]:
    if delays is not None:
        return compare_delays(experiment, out, controllers=controllers, scenarios=scenarios,
                              plant=plant, overrides=overrides, delays=delays)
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
             "of the samples (shown when not zero); peak |tau| in N m; `latched at T s (rule)` = "
             "the safety layer took the arm to damping then (loop/safety.py): the figures after are the fall's.", ""]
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
                cell += latched(results[scenario][controller])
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


def latched(metrics: dict[str, Any]) -> str:
    """', latched at T s (rule)' when the run's safety layer left active (the arm damped from
    then on, so its tracking figures are the fall's), else ''."""
    safety = metrics.get("safety")
    if not safety or safety.get("left_active_at_s") is None:
        return ""
    left = next((e for e in safety.get("events", []) if "safety: active -> " in e), "")
    rule = f" ({left.split(': ', 3)[2]})" if left.count(": ") >= 2 else ""
    return f", latched at {safety['left_active_at_s']:.3g} s{rule}"


def _joints(document: dict[str, Any]) -> list[str]:
    first = document["results"][document["scenarios"][0]][document["controllers"][0]]
    return list(first["joints"])


# ---------------------------------------------------------------------------- under delay
def plan_at_delay(experiment: str, controller: str, scenario: str, delay: float, *,
                  plant: str | None = None, overrides: Sequence[str] = ()) -> Experiment:
    """The experiment of one cell of the sweep: the arm's actuation delay set, and a
    `FILE@delay` controller adapted to it."""
    extra = [f"plant_sim.actuation_delay={delay!r}"]
    name = controller
    if controller.endswith(PER_DELAY):
        name = controller[:-len(PER_DELAY)]
        exp = compose(experiment, name, plant=plant, scenarios=[scenario], overrides=[*overrides, *extra])
        if exp.centralized:
            raise ValueError(f"--controllers {controller}: {PER_DELAY} adapts per-joint controllers only")
        kinds = {values["controller_type"] for values in exp.controllers.values()}
        if kinds == {"pid"} and exp.derived:
            # gains compose derived from the model: it derives them for the delay (nbc tune's rule)
            extra.append(f"{RUNNER_NODE}.tuned_for_delay={delay!r}")
        elif kinds == {"pid"}:
            from neural_block_control.app.tune_pid import overrides as pid_overrides, retune

            extra += pid_overrides(retune(exp, delay))
        else:
            extra += [f"{controller_node(j)}.expected_delay={delay!r}" for j in exp.joints]
    exp = compose(experiment, name, plant=plant, scenarios=[scenario], overrides=[*overrides, *extra])
    exp.controller = controller
    return exp


def compare_delays(experiment: str, out: Path, *, controllers: Sequence[str], scenarios: Sequence[str],
                   plant: str | None = None, overrides: Sequence[str] = (),
                   delays: Sequence[float]) -> dict[str, Any]:
    """Every controller on every scenario at every actuation delay: compare.md, compare.json
    and delay.png (RMS tracking error and saturated fraction against the delay)."""
    for d in delays:
        if not d >= 0.0:
            raise ValueError(f"--delays: {d!r} is not allowed; a delay must be >= 0 s")
    plans = [(d, s, c, plan_at_delay(experiment, c, s, d, plant=plant, overrides=overrides))
             for d in delays for s in scenarios for c in controllers]
    out.mkdir(parents=True, exist_ok=True)
    results: dict[str, dict[str, dict[str, Any]]] = {}
    for i, (delay, scenario, controller, exp) in enumerate(plans, 1):
        label = f"[{i}/{len(plans)}] {delay * 1e3:g} ms {scenario}/{controller}"
        _, metrics = run_in_process(exp, Progress(label))
        results.setdefault(_key(delay), {}).setdefault(scenario, {})[controller] = metrics
    document = {"experiment": experiment, "scenarios": list(scenarios), "controllers": list(controllers),
                "delays_s": [float(d) for d in delays], "results_by_delay": results}
    write_json(out / "compare.json", document)
    text = delay_markdown(document)
    (out / "compare.md").write_text(text)
    delay_figure(document, out / "delay.png")
    print(text)
    print(f"wrote {out / 'compare.md'}, {out / 'compare.json'} and {out / 'delay.png'}")
    return document


def _key(delay: float) -> str:
    return repr(float(delay))


def delay_markdown(document: dict[str, Any]) -> str:
    """Per scenario one table: delays x controllers, RMS tracking error shoulder / elbow (mrad)
    and the saturated fraction when not zero."""
    controllers, by_delay = document["controllers"], document["results_by_delay"]
    first = by_delay[_key(document["delays_s"][0])][document["scenarios"][0]][controllers[0]]
    joints = list(first["joints"])
    lines = [f"# Comparison under actuation delay: experiment `{document['experiment']}`", "",
             f"RMS tracking error from metrics_from on, {' / '.join(joints)}, in mrad; `sat` = "
             "saturated fraction (shown when not zero). The delay is plant_sim's actuation_delay: "
             "command k acts from k T + delay, the previous torque until then. `latched at T s (rule)` = "
             "the safety layer took the arm to damping (give `--set plant_sim.safety.chatter_window=0` "
             "to see a chattering law on its own).", ""]
    for scenario in document["scenarios"]:
        lines += [f"## {scenario}", "", "| delay | " + " | ".join(controllers) + " |",
                  "|---|" + "---:|" * len(controllers)]
        for d in document["delays_s"]:
            cells = []
            for controller in controllers:
                j = by_delay[_key(d)][scenario][controller]["joints"]
                cell = " / ".join(f"{1e3 * j[n]['rms_tracking_error_rad']:.4g}" for n in joints)
                sat = [j[n]["saturated_fraction"] for n in joints]
                if any(s > 0 for s in sat):
                    cell += ", sat " + " / ".join(f"{100 * s:.2g} %" for s in sat)
                cell += latched(by_delay[_key(d)][scenario][controller])
                cells.append(cell)
            lines.append(f"| {d * 1e3:g} ms | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def delay_figure(document: dict[str, Any], path: Path) -> None:
    """RMS tracking error (log scale) and saturated fraction against the delay: one column
    per joint, one line per controller (and line style per scenario)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    controllers, scenarios, delays = document["controllers"], document["scenarios"], document["delays_s"]
    by_delay = document["results_by_delay"]
    joints = list(by_delay[_key(delays[0])][scenarios[0]][controllers[0]]["joints"])
    fig, axes = plt.subplots(2, len(joints), figsize=(5.5 * len(joints), 6.5), sharex=True, squeeze=False)
    styles = ["-", "--", ":", "-."]
    x = [1e3 * d for d in delays]
    for col, joint in enumerate(joints):
        for s_index, scenario in enumerate(scenarios):
            for c_index, controller in enumerate(controllers):
                rows = [by_delay[_key(d)][scenario][controller]["joints"][joint] for d in delays]
                label = controller if len(scenarios) == 1 else f"{controller}, {scenario}"
                style = dict(color=f"C{c_index}", linestyle=styles[s_index % len(styles)], marker="o", label=label)
                axes[0][col].plot(x, [1e3 * r["rms_tracking_error_rad"] for r in rows], **style)
                axes[1][col].plot(x, [100 * r["saturated_fraction"] for r in rows], **style)
        axes[0][col].set_yscale("log")
        axes[0][col].set_title(joint)
        axes[0][col].set_ylabel("RMS tracking error (mrad)")
        axes[1][col].set_ylabel("saturated (% of samples)")
        axes[1][col].set_xlabel("actuation delay (ms)")
        for ax in axes[:, col]:
            ax.grid(True, which="both", alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
