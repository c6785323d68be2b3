"""PNG figures of recorded runs, as a reader of the paper expects them (Figures 4-7).

For each run: ``<label>_errors.png`` -- (a) ``e(x_e, y_e)`` and (b) ``theta_e`` over time,
the panels of the paper's Figures 4-7; ``<label>_path.png`` -- the robot's path beside
the reference in the plane; ``<label>_commands.png`` -- ``v_c`` and ``w_c`` over time.
For several runs also ``comparison_errors.png``. matplotlib is imported inside the
functions, with the Agg backend, so nothing else of the package ever loads it.
"""

from __future__ import annotations

import threading
from pathlib import Path

# pyplot's figures are global state: one thread draws at a time (dwmr experiment --jobs).
_PYPLOT = threading.Lock()


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


# Fixed margins for the figures of every run (two panels over time, or the path): the
# constrained layout's solver cost 0.3 s of the 0.8 s a run's three figures took, and
# zlib's level 1 (PNG files about a fifth larger) saves most of the rest.
_TWO_PANELS = dict(left=0.1, right=0.97, bottom=0.09, top=0.9, hspace=0.2)
_ONE_PANEL = dict(left=0.12, right=0.96, bottom=0.09, top=0.94)


def _panels(plt, rows: int, figsize, margins: dict):
    fig, axes = plt.subplots(rows, 1, figsize=figsize, sharex=True)
    fig.subplots_adjust(**margins)
    return fig, axes


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, pil_kwargs={"compress_level": 1})
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def plot_errors(run, path: Path, *, title: str) -> Path:
    plt = _pyplot()
    fig, (ax_e, ax_t) = _panels(plt, 2, (8, 6), _TWO_PANELS)
    ax_e.plot(run.t, run.e, color="tab:blue", lw=1.2)
    ax_e.set_ylabel(r"$e(x_e, y_e)$ (m)")
    ax_e.set_title("(a) position error", loc="left", fontsize=10)
    ax_t.plot(run.t, run.theta_e, color="tab:red", lw=1.2)
    ax_t.axhline(0.0, color="0.6", lw=0.8)
    ax_t.set_ylabel(r"$\theta_e$ (rad)")
    ax_t.set_xlabel("time (s)")
    ax_t.set_title(r"(b) heading error", loc="left", fontsize=10)
    for ax in (ax_e, ax_t):
        ax.grid(True, alpha=0.3)
    fig.suptitle(title)
    return _save(fig, path)


def plot_path(run, path: Path, *, title: str) -> Path:
    plt = _pyplot()
    fig, ax = _panels(plt, 1, (6.5, 6.5), _ONE_PANEL)
    ax.plot(run.x_r, run.y_r, "--", color="0.35", lw=1.4, label="reference")
    ax.plot(run.x, run.y, color="tab:blue", lw=1.2, label="robot (odometry)")
    ax.plot(run.x_r[:1], run.y_r[:1], "o", color="0.35", ms=6, label="reference start")
    ax.plot(run.x[:1], run.y[:1], "s", color="tab:blue", ms=6, label="robot start")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=9)
    ax.set_title(title)
    return _save(fig, path)


def plot_commands(run, path: Path, *, title: str) -> Path:
    plt = _pyplot()
    fig, (ax_v, ax_w) = _panels(plt, 2, (8, 6), _TWO_PANELS)
    if run.cmd_t.size:
        ax_v.step(run.cmd_t, run.v_cmd, where="post", color="tab:green", lw=1.0)
        ax_w.step(run.cmd_t, run.w_cmd, where="post", color="tab:purple", lw=1.0)
    else:
        for ax in (ax_v, ax_w):
            ax.text(0.5, 0.5, "no commands recorded", ha="center", va="center",
                    transform=ax.transAxes, color="0.4")
    ax_v.set_ylabel(r"$v_c$ (m/s)")
    ax_w.set_ylabel(r"$w_c$ (rad/s)")
    ax_w.set_xlabel("time (s)")
    for ax in (ax_v, ax_w):
        ax.grid(True, alpha=0.3)
    fig.suptitle(title)
    return _save(fig, path)


def plot_run(run, out_dir: str | Path, *, label: str | None = None) -> list[Path]:
    """The three figures of one run under ``out_dir``; returns their paths."""
    out = Path(out_dir)
    label = label or run.label
    what = f"{label} ({run.reference})"
    with _PYPLOT:
        return [plot_errors(run, out / f"{label}_errors.png", title=f"Tracking errors - {what}"),
                plot_path(run, out / f"{label}_path.png", title=f"Path - {label}"),
                plot_commands(run, out / f"{label}_commands.png", title=f"Commands - {label}")]


def plot_comparison(runs, out_dir: str | Path, *, labels=None) -> Path:
    """``e(t)`` and ``theta_e(t)`` of several runs on shared axes."""
    plt = _pyplot()
    labels = labels or [r.label for r in runs]
    fig, (ax_e, ax_t) = _panels(plt, 2, (8, 6), _TWO_PANELS)
    for run, label in zip(runs, labels, strict=True):
        ax_e.plot(run.t, run.e, lw=1.1, label=label)
        ax_t.plot(run.t, run.theta_e, lw=1.1, label=label)
    ax_e.set_ylabel(r"$e(x_e, y_e)$ (m)")
    ax_t.set_ylabel(r"$\theta_e$ (rad)")
    ax_t.set_xlabel("time (s)")
    for ax in (ax_e, ax_t):
        ax.grid(True, alpha=0.3)
    ax_e.legend(loc="best", fontsize=9)
    fig.suptitle("Tracking errors")
    return _save(fig, Path(out_dir) / "comparison_errors.png")


def plot_timed_path(rows, path: Path, *, title: str) -> Path:
    """A time-parameterised path (``dwmr timeparam``): the path in the plane, forward and
    reverse legs apart, and its speed ``v_r(t)`` and turn rate ``w_r(t)``; ``rows`` are
    ``t, x, y, theta, v, w``."""
    import numpy as np

    plt = _pyplot()
    rows = np.asarray(rows)
    t, x, y, v, w = rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 4], rows[:, 5]
    fig = plt.figure(figsize=(11, 5.5), constrained_layout=True)
    grid = fig.add_gridspec(2, 2, width_ratios=(1, 1.3))
    ax_p = fig.add_subplot(grid[:, 0])
    for mask, color, label in ((v > 1e-9, "tab:blue", "forward"),
                               (v < -1e-9, "tab:orange", "reverse")):
        ax_p.plot(np.where(mask, x, np.nan), np.where(mask, y, np.nan), color=color, lw=1.6,
                  label=label)
    ax_p.plot(x[:1], y[:1], "o", color="0.3", ms=6, label="start")
    ax_p.plot(x[-1:], y[-1:], "s", color="0.3", ms=6, label="end (at rest)")
    ax_p.set_aspect("equal", adjustable="datalim")
    ax_p.set_xlabel("x (m)")
    ax_p.set_ylabel("y (m)")
    ax_p.grid(True, alpha=0.3)
    ax_p.legend(loc="best", fontsize=9)
    ax_v = fig.add_subplot(grid[0, 1])
    ax_w = fig.add_subplot(grid[1, 1], sharex=ax_v)
    ax_v.plot(t, v, color="tab:green", lw=1.2)
    ax_v.set_ylabel(r"$v_r$ (m/s)")
    ax_w.plot(t, w, color="tab:purple", lw=1.2)
    ax_w.set_ylabel(r"$w_r$ (rad/s)")
    ax_w.set_xlabel("time (s)")
    for ax in (ax_v, ax_w):
        ax.axhline(0.0, color="0.6", lw=0.8)
        ax.grid(True, alpha=0.3)
    fig.suptitle(title)
    return _save(fig, path)
