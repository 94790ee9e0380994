"""`nbc report BAG [BAG ...] --out DIR`: a run's figures and metrics from its bag (no ROS).

Writes, in DIR:
- metrics.json: the run's metrics.json (docs/method.md, "Metrics") with mode "bag", computed by the same
  function as every live run; with several bags {"mode": "bag", "runs": [...]} and, per bag,
  metrics_<bag>.json;
- the paper's figures, as PNG and SVG: fig3_shoulder_position, fig4_elbow_position
  (reference x_d solid, plant position chi1 dashed, neural state x1 dash-dot),
  fig5_identification_error, fig6_tracking_error, fig7_torque (limits as horizontal lines),
  and latency_histogram when the bag has step timing with latencies;
- report.html: one self-contained page (PNG figures embedded, SVGs linked, the metrics
  table, and with several bags a comparison table; the bags are overlaid in every figure).
"""
from __future__ import annotations

import base64
import html
import json
import math
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from neural_block_control.bag.loader import BagRun, load
from neural_block_control.core.metrics import to_json_safe

COLORS = ("tab:blue", "tab:red", "tab:green", "tab:purple", "tab:orange", "tab:brown")
FIG_NAMES = {"fig3": "Fig. 3", "fig4": "Fig. 4", "fig5": "Fig. 5", "fig6": "Fig. 6", "fig7": "Fig. 7"}


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"figure.dpi": 100, "savefig.dpi": 100, "axes.grid": True,
                         "grid.alpha": 0.3, "lines.linewidth": 1.0, "font.size": 9,
                         "legend.fontsize": 8, "svg.fonttype": "none",
                         "axes.formatter.limits": (-3, 4)})
    return plt


def _signal(run: BagRun, joint: str, name: str) -> np.ndarray:
    return run.series.signals[joint].get(name, np.full(run.series.k.size, np.nan))


def _has(run: BagRun, joint: str, name: str) -> bool:
    values = run.series.signals[joint].get(name)
    return values is not None and bool(np.isfinite(values).any())


# ------------------------------------------------------------------------------- figures
def _margins(fig: Any, rows: int = 1) -> None:
    """Fixed margins: tight_layout would cost more than drawing the figure."""
    height = fig.get_figheight()
    fig.subplots_adjust(left=0.14, right=0.97, top=1 - 0.32 / height, bottom=0.5 / height,
                        hspace=0.25)


def fig_position(plt: Any, runs: Sequence[BagRun], joint: str, number: int) -> Any:
    """Figs. 3 / 4: reference (solid), plant position chi1 (dashed), neural x1 (dash-dot)."""
    fig, ax = plt.subplots(figsize=(7.0, 3.6))
    first = runs[0]
    ax.plot(first.series.time, _signal(first, joint, "reference"), "-", color="black",
            label="reference $x_d$")
    for run, color in zip(runs, COLORS):
        suffix = f" ({run.label})" if len(runs) > 1 else ""
        ax.plot(run.series.time, _signal(run, joint, "position"), "--", color=color,
                label=r"plant $\chi_1$" + suffix)
        if _has(run, joint, "x1"):
            ax.plot(run.series.time, _signal(run, joint, "x1"), "-.", color=color, alpha=0.8,
                    label="neural $x_1$" + suffix)
    ax.set(title=f"Fig. {number}: {joint} position", xlabel="time (s)", ylabel="position (rad)")
    ax.legend(loc="lower right")
    _margins(fig)
    return fig


def _per_joint(plt: Any, runs: Sequence[BagRun], title: str, ylabel: str,
               series: Callable[[BagRun, str], np.ndarray | None],
               extra: Callable[[Any, BagRun, str, str], None] | None = None) -> Any:
    joints = runs[0].joints
    fig, axes = plt.subplots(len(joints), 1, figsize=(7.0, 2.4 * len(joints) + 0.4), sharex=True,
                             squeeze=False)
    for ax, joint in zip(axes[:, 0], joints):
        for run, color in zip(runs, COLORS):
            if joint not in run.joints:
                continue
            values = series(run, joint)
            if values is not None:
                ax.plot(run.series.time, values, "-", color=color, label=run.label)
            if extra is not None:
                extra(ax, run, joint, color)
        ax.set_ylabel(f"{joint}\n{ylabel}")
        if len(runs) > 1:
            ax.legend(loc="upper right")
    axes[0, 0].set_title(title)
    axes[-1, 0].set_xlabel("time (s)")
    _margins(fig, rows=len(joints))
    return fig


def fig_identification(plt: Any, runs: Sequence[BagRun]) -> Any:
    """Fig. 5: identification errors chi1 - x1 (rad), every joint."""
    return _per_joint(plt, runs, r"Fig. 5: identification error $\chi_1 - x_1$", "error (rad)",
                      lambda run, j: _signal(run, j, "identification_error") if _has(run, j, "identification_error") else None)


def fig_tracking(plt: Any, runs: Sequence[BagRun]) -> Any:
    """Fig. 6: tracking errors x_d - chi1 (rad)."""
    return _per_joint(plt, runs, r"Fig. 6: tracking error $x_d - \chi_1$", "error (rad)",
                      lambda run, j: _signal(run, j, "reference") - _signal(run, j, "position"))


def fig_torque(plt: Any, runs: Sequence[BagRun]) -> Any:
    """Fig. 7: applied torques with the actuator limits as horizontal lines."""
    def limits(ax: Any, run: BagRun, joint: str, color: str) -> None:
        limit = run.effort_limits.get(joint, math.nan)
        if run is runs[0] and math.isfinite(limit):
            for sign in (1, -1):
                ax.axhline(sign * limit, color="black", linestyle=":", linewidth=1.0,
                           label=f"limit ±{limit:g} N m" if sign > 0 else None)
            ax.legend(loc="upper right")
    return _per_joint(plt, runs, "Fig. 7: torque", "torque (N m)",
                      lambda run, j: _signal(run, j, "effort"), limits)


def fig_latency(plt: Any, runs: Sequence[BagRun]) -> Any | None:
    """Histogram of state-to-command latencies (from /plant_sim/step_timing)."""
    with_latency = [r for r in runs if r.series.latencies().size]
    if not with_latency:
        return None
    fig, ax = plt.subplots(figsize=(7.0, 3.2))
    high = max(float(np.percentile(r.series.latencies(), 99.9)) for r in with_latency) * 1e3
    bins = np.linspace(0.0, max(high, 1e-3), 60)
    for run, color in zip(runs, COLORS):
        if run.series.latencies().size:
            ms = run.series.latencies() * 1e3
            ax.hist(np.clip(ms, 0, bins[-1]), bins=bins, color=color, alpha=0.5,
                    label=f"{run.label}: p50 {np.percentile(ms, 50):.3f} ms, p99 {np.percentile(ms, 99):.3f} ms")
    ax.set(title="Latency: state published to command received", xlabel="latency (ms, last bin: beyond)",
           ylabel="samples")
    ax.legend(loc="upper right")
    _margins(fig)
    return fig


# ------------------------------------------------------------------------------- tables
ROWS = (("rms_tracking_error_rad", "RMS tracking error", 1e3, "mrad", 4),
        ("max_abs_tracking_error_rad", "max |tracking error|", 1e3, "mrad", 4),
        ("rms_identification_error_rad", "RMS identification error", 1e3, "mrad", 5),
        ("peak_abs_effort_nm", "peak |torque|", 1.0, "N m", 2),
        ("effort_limit_nm", "torque limit", 1.0, "N m", 1),
        ("saturated_fraction", "saturated", 100.0, "%", 2))


def _fmt(value: Any, scale: float, digits: int) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value * scale:.{digits}f}"


def metrics_html(run: BagRun) -> str:
    m = run.metrics
    head = "".join(f"<th>{html.escape(j)}</th>" for j in m["joints"])
    body = []
    for key, label, scale, unit, digits in ROWS:
        cells = "".join(f"<td>{_fmt(m['joints'][j].get(key), scale, digits)}</td>" for j in m["joints"])
        body.append(f"<tr><th>{label} ({unit})</th>{cells}</tr>")
    timing = m.get("timing")
    facts = [f"experiment <b>{html.escape(str(m['experiment']))}</b>",
             f"controller <b>{html.escape(str(m['controller']))}</b>",
             f"{m['steps']} samples, T = {m['sample_time_s'] * 1e3:g} ms, {m['sim_time_s']:.2f} s",
             f"errors from {m['metrics_from_s']:g} s"]
    if run.source_mode:
        facts.append(f"run mode: {html.escape(run.source_mode)}")
    if timing:
        facts.append(f"late or missing commands {timing['late_or_missing_commands']}, latency p50 "
                     f"{_fmt(timing['latency_p50_s'], 1e3, 3)} ms, p99 {_fmt(timing['latency_p99_s'], 1e3, 3)} ms")
    return (f"<h3>{html.escape(run.label)}</h3><p>{'; '.join(facts)}</p>"
            f"<table><tr><th></th>{head}</tr>{''.join(body)}</table>")


def comparison_html(runs: Sequence[BagRun]) -> str:
    """Per joint and figure, one column per bag, plus each bag's ratio to the first."""
    head = "".join(f"<th>{html.escape(r.label)}</th>" for r in runs)
    ratio_head = "".join(f"<th>{html.escape(r.label)} / {html.escape(runs[0].label)}</th>" for r in runs[1:])
    rows = []
    for joint in runs[0].joints:
        for key, label, scale, unit, digits in ROWS[:4]:
            values = [r.metrics["joints"].get(joint, {}).get(key) for r in runs]
            cells = "".join(f"<td>{_fmt(v, scale, digits)}</td>" for v in values)
            ratios = "".join(
                f"<td>{(v / values[0]):.3f}</td>" if v is not None and values[0] and math.isfinite(v)
                and math.isfinite(values[0]) else "<td>-</td>" for v in values[1:])
            rows.append(f"<tr><th>{html.escape(joint)}</th><th>{label} ({unit})</th>{cells}{ratios}</tr>")
    return (f"<h2>Comparison</h2><table><tr><th>joint</th><th></th>{head}{ratio_head}</tr>"
            f"{''.join(rows)}</table>")


PAGE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<style>
body {{ font-family: sans-serif; max-width: 60em; margin: 1em auto; color: #222; }}
table {{ border-collapse: collapse; margin: 0.5em 0 1.5em; }}
th, td {{ border: 1px solid #ccc; padding: 0.2em 0.6em; text-align: right; }}
th {{ background: #f4f4f4; }}
figure {{ margin: 1em 0; }} img {{ max-width: 100%; }}
figcaption {{ font-size: 0.9em; color: #555; }}
</style></head><body>
<h1>{title}</h1>
<p>Made by <code>nbc report</code> from {bags}. Generated {date}.</p>
<h2>Metrics</h2>
{metrics}
{comparison}
<h2>Figures</h2>
{figures}
</body></html>
"""


def write_report(bags: Sequence[Path | str], out: Path | str, *,
                 progress: Callable[[str], Callable[[int, int], None] | None] | None = None,
                 formats: Sequence[str] = ("png", "svg"), jobs: int | None = None) -> dict[str, Any]:
    """Load the bags, write metrics, figures and report.html into out; returns a summary
    {metrics, figures, seconds}."""
    start = time.perf_counter()
    runs = [load(bag, progress=progress(f"reading {Path(bag).name}") if progress else None) for bag in bags]
    summary = write_runs_report(runs, out, progress=progress, formats=formats, jobs=jobs)
    summary["seconds"] = time.perf_counter() - start
    return summary


def write_runs_report(runs: Sequence[BagRun], out: Path | str, *,
                      progress: Callable[[str], Callable[[int, int], None] | None] | None = None,
                      formats: Sequence[str] = ("png", "svg"), jobs: int | None = None,
                      write_metrics: bool = True) -> dict[str, Any]:
    """Metrics, figures and report.html of runs already loaded (from bags, or made in process)."""
    start = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _unique_names(runs)
    document = runs[0].metrics if len(runs) == 1 else {"mode": "bag", "runs": [r.metrics for r in runs]}
    if write_metrics:
        for run in runs:
            path = out / f"metrics_{run.name}.json"
            path.write_text(json.dumps(to_json_safe(run.metrics), indent=2, allow_nan=False) + "\n")
        (out / "metrics.json").write_text(json.dumps(to_json_safe(document), indent=2, allow_nan=False) + "\n")

    figures = _figure_list(runs)
    tick = progress("figures") if progress else None
    written = _render(figures, runs, out, formats, jobs, tick)
    blocks = []
    for stem, caption in written:
        png = out / f"{stem}.png"
        src = ("data:image/png;base64," + base64.b64encode(png.read_bytes()).decode()) if png.exists() else f"{stem}.svg"
        link = f' (<a href="{stem}.svg">SVG</a>)' if "svg" in formats else ""
        blocks.append(f'<figure><img src="{src}" alt="{html.escape(caption)}">'
                      f"<figcaption>{html.escape(caption)}{link}</figcaption></figure>")
    title = "Run report: " + ", ".join(r.label for r in runs)
    page = PAGE.format(title=html.escape(title), bags=", ".join(f"<code>{html.escape(str(r.path))}</code>" for r in runs),
                       date=time.strftime("%Y-%m-%d %H:%M:%S"), metrics="".join(metrics_html(r) for r in runs),
                       comparison=comparison_html(runs) if len(runs) > 1 else "", figures="".join(blocks))
    (out / "report.html").write_text(page)
    return {"metrics": document, "runs": runs, "figures": [s for s, _ in written],
            "seconds": time.perf_counter() - start}


def _figure_list(runs: Sequence[BagRun]) -> list[tuple[str, str, Callable[[Any], Any]]]:
    """(file stem, caption, function of pyplot making the figure or None)."""
    figures: list[tuple[str, str, Callable[[Any], Any]]] = []
    for number, joint in zip((3, 4), runs[0].joints):
        figures.append((f"fig{number}_{joint}_position", f"Fig. {number}: {joint} position",
                        lambda plt, joint=joint, number=number: fig_position(plt, runs, joint, number)))
    for joint in runs[0].joints[2:]:  # more joints than the paper's two: one position figure each
        figures.append((f"fig_{joint}_position", f"{joint} position",
                        lambda plt, joint=joint: fig_position(plt, runs, joint, 0)))
    figures += [("fig5_identification_error", "Fig. 5: identification errors", lambda plt: fig_identification(plt, runs)),
                ("fig6_tracking_error", "Fig. 6: tracking errors", lambda plt: fig_tracking(plt, runs)),
                ("fig7_torque", "Fig. 7: torques and their limits", lambda plt: fig_torque(plt, runs)),
                ("latency_histogram", "Latency histogram", lambda plt: fig_latency(plt, runs))]
    return figures


def _draw(figures: Sequence[tuple[str, str, Callable[[Any], Any]]], out: Path, formats: Sequence[str],
          tick: Callable[[int, int], None] | None = None, total: int = 0) -> list[str]:
    plt = _plt()
    done = []
    for i, (stem, _, make) in enumerate(figures):
        fig = make(plt)
        if fig is not None:
            for fmt in formats:
                fig.savefig(out / f"{stem}.{fmt}", format=fmt)
            plt.close(fig)
            done.append(stem)
        if tick is not None:
            tick(i + 1, total or len(figures))
    return done


def _render(figures: list[tuple[str, str, Callable[[Any], Any]]], runs: Sequence[BagRun], out: Path,
            formats: Sequence[str], jobs: int | None, tick: Callable[[int, int], None] | None
            ) -> list[tuple[str, str]]:
    """Draw the figures, on two processes when there are two cores: a forked child draws
    every other figure (importing matplotlib and drawing cost more than reading the bag)."""
    import multiprocessing
    import os

    jobs = jobs if jobs is not None else min(2, os.cpu_count() or 1)
    stems: set[str] = set()
    child = None
    mine = figures
    if jobs > 1 and len(figures) > 1 and "fork" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("fork")
        theirs, mine = figures[1::2], figures[0::2]
        receive, send = ctx.Pipe(duplex=False)

        def work() -> None:
            try:
                send.send(("ok", _draw(theirs, out, formats)))
            except BaseException as error:  # reported by the parent
                send.send(("error", repr(error)))

        child = ctx.Process(target=work, daemon=True)
        child.start()
    stems.update(_draw(mine, out, formats, tick, len(figures)))
    if child is not None:
        status, value = receive.recv()
        child.join()
        if status != "ok":
            raise RuntimeError(f"drawing figures failed: {value}")
        stems.update(value)
    if tick is not None:
        tick(len(figures), len(figures))
    return [(stem, caption) for stem, caption, _ in figures if stem in stems]


def _unique_names(runs: Sequence[BagRun]) -> None:
    seen: dict[str, int] = {}
    for run in runs:
        if run.name in seen:
            seen[run.name] += 1
            run.name = f"{run.name}_{seen[run.name]}"
        else:
            seen[run.name] = 0
