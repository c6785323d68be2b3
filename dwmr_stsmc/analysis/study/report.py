"""A study's plots (PNG) and ``report.md``: its table and plots with the configuration.

- ``dist_<metric>.png``: the distribution of a metric per controller, a panel per trajectory;
- ``vs_<field>_<trajectory>.png``: each metric against a varied field, a dot per run and
  the p95 per bin (grid values, or ten equal bins of a uniform range) per controller;
- ``worst_e.png``: e(t) of each controller's worst sampled run (largest e_rms), run again
  through the scalar closed loop.

matplotlib is imported inside the functions, with the Agg backend (like
:mod:`dwmr_stsmc.analysis.plotting`), so nothing else of the package loads it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

# Metrics plotted (core/metrics.py keys) with their axis labels.
PLOT_METRICS = {
    "e_rms": "RMS of e (m)", "theta_rms": "RMS of theta_e (rad)", "e_max": "max e (m)",
    "settling_s": "settling time (s)", "tv_v": "total variation of v_c (m/s^2)",
    "tv_w": "total variation of w_c (rad/s^2)",
    "chatter_power_v": "increment power of v_c (m^2/s^3)",
    "chatter_power_w": "increment power of w_c (rad^2/s^3)",
    "torque_saturated_s": "time in torque saturation (s)",
}
# Columns of the report's table: (metric, header, format).
TABLE_METRICS = (("e_rms", "e_rms (m)", ".3g"), ("theta_rms", "theta_rms (rad)", ".3g"),
                 ("tv_w", "tv_w (rad/s^2)", ".3g"), ("chatter_power_w", "power_w (rad^2/s^3)",
                                                     ".3g"))
DPI = 80


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> str:
    """The figure as a PNG of at most 256 colours (a scatter of thousands of anti-aliased
    dots compresses three to four times better so); plain matplotlib output without
    Pillow."""
    import io

    import matplotlib.pyplot as plt

    buffer = io.BytesIO()
    fig.savefig(buffer, dpi=DPI, format="png")
    plt.close(fig)
    try:
        from PIL import Image
    except ImportError:          # pragma: no cover - matplotlib depends on Pillow
        path.write_bytes(buffer.getvalue())
        return path.name
    buffer.seek(0)
    with Image.open(buffer) as image:
        image.convert("RGB").quantize(colors=256).save(path, format="PNG", optimize=True)
    return path.name


def _log_scale(values: np.ndarray) -> bool:
    positive = values[values > 0]
    return positive.size > 0 and positive.size == values.size and \
        positive.max() / positive.min() > 30.0


def _as_float(values: np.ndarray) -> np.ndarray:
    return np.asarray(values, dtype=float)


def _robot_axis(robots, v) -> tuple[np.ndarray, bool]:
    """Per robot, its value of the varied field ``v`` as a plot's x (a non-numeric grid:
    the place of the value among the grid's sorted values), and whether it is numeric."""
    if not v.is_grid:
        return robots.column(v.name), True
    grid = np.asarray(list(v.values))
    index = robots.grid_index(v.name)
    if grid.dtype.kind in "fiu":
        return grid[index], True
    order = sorted(set(v.values))
    return np.asarray([order.index(x) for x in v.values])[index], False


def write_plots(spec, table, worst: dict, out: Path) -> list[str]:
    """Every plot of the study into ``out`` (``table``: its
    :class:`~dwmr_stsmc.analysis.study.results.RunTable`); their file names."""
    if not spec.total:
        return []
    plt = _pyplot()
    labels = [c.label for c in spec.controllers]
    trajs = list(spec.trajectories)
    colors = {label: f"C{i % 10}" for i, label in enumerate(labels)}
    files = []
    metrics = [m for m in PLOT_METRICS if m in table.columns]
    for metric in metrics:
        fig, axes = plt.subplots(1, len(trajs), figsize=(2.2 + 1.1 * len(labels) * len(trajs),
                                                         3.6), squeeze=False,
                                 constrained_layout=True)
        for ax, traj in zip(axes[0], trajs, strict=True):
            data = [_as_float(table.values(metric, traj, label)) for label in labels]
            data = [d[np.isfinite(d)] for d in data]
            shown = [d if d.size else np.array([np.nan]) for d in data]
            ax.boxplot(shown, whis=(5, 95), showfliers=True, widths=0.6,
                       flierprops={"markersize": 2, "alpha": 0.4})
            ax.set_xticks(range(1, len(labels) + 1), labels, rotation=30, ha="right",
                          fontsize=8)
            allv = np.concatenate(data) if data else np.array([])
            if _log_scale(allv):
                ax.set_yscale("log")
            ax.set_title(traj, fontsize=10)
            ax.grid(True, alpha=0.3, axis="y")
        axes[0][0].set_ylabel(PLOT_METRICS[metric])
        fig.suptitle(f"{PLOT_METRICS[metric]}: box 25-75 %, whiskers 5-95 %", fontsize=10)
        files.append(_save(fig, out / f"dist_{metric}.png"))
    for v in spec.vary:
        xs, _ = _robot_axis(table.robots, v)
        xs = xs.astype(float)
        for traj in trajs:
            cols = 3
            rows = math.ceil(len(metrics) / cols)
            fig, axes = plt.subplots(rows, cols, figsize=(11, 2.6 * rows), squeeze=False,
                                     constrained_layout=True)
            # The grid's spare axes (a last row not full) get no metric: turned off below.
            for ax, metric in zip(axes.flat, metrics, strict=False):
                y_all = _as_float(table.columns[metric])
                for label in labels:
                    y = _as_float(table.values(metric, traj, label))
                    ax.plot(xs, y, ".", ms=2, alpha=0.25, color=colors[label])
                    centres, p95 = _binned_p95(xs, y, v)
                    ax.plot(centres, p95, "-", lw=1.5, color=colors[label], label=label)
                finite = y_all[np.isfinite(y_all)]
                if _log_scale(finite):
                    ax.set_yscale("log")
                ax.set_ylabel(PLOT_METRICS[metric], fontsize=8)
                ax.set_xlabel(v.column, fontsize=8)
                ax.grid(True, alpha=0.3)
            for ax in list(axes.flat)[len(metrics):]:
                ax.axis("off")
            axes.flat[0].legend(fontsize=7, loc="best")
            fig.suptitle(f"{traj}: metrics against {v.column} (dots: runs; lines: p95 per "
                         "bin)", fontsize=10)
            files.append(_save(fig, out / f"vs_{v.column}_{traj}.png"))
    if worst:
        fig, axes = plt.subplots(1, len(trajs), figsize=(5 * len(trajs), 3.6), squeeze=False,
                                 constrained_layout=True)
        for ax, traj in zip(axes[0], trajs, strict=True):
            for label in labels:
                entry = worst.get(traj, {}).get(label)
                if entry and "history" in entry:
                    t, e = entry["history"]
                    ax.plot(t, np.maximum(e, 1e-6), lw=1.0, color=colors[label],
                            label=f"{label} (run {entry['run']})")
            ax.set_yscale("log")
            ax.set_xlabel("time (s)")
            ax.set_ylabel("e (m)")
            ax.set_title(f"{traj}: worst sampled run per controller", fontsize=10)
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=7, loc="best")
        files.append(_save(fig, out / "worst_e.png"))
    return files


def _binned_p95(x: np.ndarray, y: np.ndarray, vary) -> tuple[np.ndarray, np.ndarray]:
    """p95 of ``y`` per grid value, or in ten equal bins of a uniform range."""
    ok = np.isfinite(y)
    x, y = x[ok], y[ok]
    if vary.is_grid or np.unique(x).size <= 10:
        centres = np.unique(x)
        return centres, np.array([np.percentile(y[x == c], 95) for c in centres])
    edges = np.linspace(vary.low, vary.high, 11)
    which = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, 9)
    centres, p95 = [], []
    for b in range(10):
        sel = which == b
        if sel.any():
            centres.append(0.5 * (edges[b] + edges[b + 1]))
            p95.append(np.percentile(y[sel], 95))
    return np.array(centres), np.array(p95)


# --- tables ------------------------------------------------------------------------------

def _cell(stat: dict, fmt: str) -> str:
    return " / ".join("-" if stat.get(k) is None else f"{stat[k]:{fmt}}"
                      for k in ("median", "p95", "max"))


def summary_table(summary: dict, *, markdown: bool = False) -> str:
    """The study's table: per trajectory and controller, diverged runs and median / p95 /
    max of e_rms, theta_rms and the chattering of w (total variation, increment power)."""
    heads = ["trajectory", "controller", "diverged"] + [f"{h} med / p95 / max"
                                                        for _, h, _ in TABLE_METRICS]
    rows = []
    for traj, by in summary["by_trajectory"].items():
        for label, st in by.items():
            rows.append([traj, label, f"{st['diverged']}/{summary['runs']}"]
                        + [_cell(st[m], fmt) if m in st else "-" for m, _, fmt in TABLE_METRICS])
    if markdown:
        lines = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        return "\n".join(lines)
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h)
              for i, h in enumerate(heads)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(heads, widths, strict=True)),
             "  ".join("-" * w for w in widths)]
    lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    return "\n".join(lines)


def breaking_table(summary: dict, *, markdown: bool = True) -> str:
    """Per grid field: the value at which each controller's p95 e_rms first exceeds 5 cm."""
    grid = summary.get("grid") or {}
    lines = []
    for column, by_traj in grid.items():
        for traj, by in by_traj.items():
            for label, entry in by.items():
                values = entry["values"]
                where = entry["breaks_at"]
                text = ("not within " + f"[{values[0]}, {values[-1]}]" if where is None else
                        f"already at {where}" if where == values[0] else f"{where}")
                curve = ", ".join(f"{x}: {'-' if p is None else f'{p:.3g}'}"
                                  for x, p in zip(values, entry["e_rms_p95"], strict=True))
                lines.append(f"| {column} | {traj} | {label} | {text} | {curve} |")
    if not lines:
        return ""
    return "\n".join(["| varied | trajectory | controller | p95 e_rms > 5 cm at | "
                      "p95 e_rms (m) per value |", "|---|---|---|---|---|", *lines])


def write_report(spec, summary: dict, out: Path, *, argv=None) -> Path:
    """``report.md``: the configuration that reproduces the study, its table, breaking
    points and plots."""
    import shlex

    import yaml

    lines = [f"# Study: {', '.join(spec.trajectories)} x "
             f"{', '.join(c.label for c in spec.controllers)}", "",
             f"{summary['runs']} sampled robots per trajectory and controller "
             f"({summary['rows']} runs of {spec.duration:g} s), profile `{spec.profile}`, "
             f"seed {spec.seed}; every controller sees the same robots. Computed in "
             f"{summary['wall_s']:.1f} s on {summary['backend']} "
             f"(engine {summary['engine']}, {summary['chunks']['computed']} chunks computed, "
             f"{summary['chunks']['kept']} kept from before).", "",
             "## Reproduce", "", "```", "dwmr study study.yaml      # in this folder", "```"]
    if argv:
        lines += ["", "Command line:", "", "```", shlex.join(argv), "```"]
    lines += ["", "`study.yaml`:", "", "```yaml",
              yaml.safe_dump(spec.to_mapping(), sort_keys=False).rstrip(), "```", "",
              "## Results", "", "Median / p95 / max over the sampled robots; diverged: runs that "
              "left 1 m (dist_stop), counted in every statistic.", "",
              summary_table(summary, markdown=True), ""]
    breaks = breaking_table(summary)
    if breaks:
        lines += ["## Where each controller breaks", "", breaks, ""]
    plots = summary.get("plots") or []
    if plots:
        lines += ["## Plots", ""]
        lines += [f"![{name}]({name})" for name in plots]
        lines.append("")
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path
