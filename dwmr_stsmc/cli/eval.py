"""``dwmr eval BAG...``: the paper's figures of merit from recorded runs, in the layout of
its Table 1 (bags as columns), as JSON or with plots. What is read from a bag and how the
figures follow: :mod:`dwmr_stsmc.analysis.evaluate`."""

from __future__ import annotations

import math
import sys
from pathlib import Path

from dwmr_stsmc.analysis.evaluate import load_run, metrics_of
from dwmr_stsmc.analysis.strict_json import dumps
from dwmr_stsmc.cli.options import name_value, pose
from dwmr_stsmc.core.errors import DwmrError
from dwmr_stsmc.core.metrics import STEADY_WINDOW_S

ROWS = (("e_rms", "e RMS (m)"), ("theta_rms", "theta_e RMS (rad)"),
        ("e_ss", "e steady (m)"), ("theta_ss", "theta_e steady (rad)"),
        ("e_max", "e max (m)"), ("theta_max", "theta_e max (rad)"),
        ("tv_v", "chatter TV v (m/s^2)"), ("tv_w", "chatter TV w (rad/s^2)"),
        ("chatter_v_hz", "chatter v (Hz)"), ("chatter_w_hz", "chatter w (Hz)"),
        ("duration_s", "duration (s)"), ("samples", "samples"),
        ("delay_s", "delay at the end (s)"), ("held_ticks", "held ticks"))


def _fmt(value) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, int):
        return str(value)
    if value == 0 or 1e-3 <= abs(value) < 1e4:
        return f"{value:.4f}"
    return f"{value:.3g}"


def format_table(results: list[dict], labels: list[str]) -> str:
    """Metrics as rows, bags as columns (the layout of the paper's Table 1)."""
    width = max(12, *(len(lbl) for lbl in labels))
    head = f"{'':22s}" + "".join(f"{lbl:>{width + 2}s}" for lbl in labels)
    lines = [head]
    for key, name in ROWS:
        lines.append(f"{name:22s}" + "".join(f"{_fmt(r.get(key)):>{width + 2}s}" for r in results))
    return "\n".join(lines)


def _labels(runs_paths: list[str]) -> list[str]:
    """Short column names: the bag's name, with its folder when names repeat."""
    def base(path: Path) -> str:
        return path.stem if path.suffix in (".mcap", ".db3", ".bag") else path.name

    paths = [Path(p) for p in runs_paths]
    bases = [base(p) for p in paths]
    labels = [f"{p.resolve().parent.name}_{b}" if bases.count(b) > 1 else b
              for p, b in zip(paths, bases, strict=True)]
    seen: dict[str, int] = {}
    out = []
    for label in labels:
        seen[label] = seen.get(label, 0) + 1
        out.append(label if seen[label] == 1 else f"{label}_{seen[label]}")
    return out


def add_arguments(parser) -> None:
    parser.add_argument("bags", nargs="+", metavar="BAG",
                        help="rosbag2 directory (MCAP or sqlite3), .mcap, .db3 or ROS 1 .bag")
    parser.add_argument("--odom-topic", default="odom",
                        help="odometry topic (default odom; /RosAria/pose is tried next)")
    parser.add_argument("--reference-topic", default="reference_sample",
                        help="reference: sampled stream (Odometry/PoseStamped) or nav_msgs/Path "
                             "(default reference_sample, then reference)")
    parser.add_argument("--cmd-topic", default="cmd_vel", help="command topic (default cmd_vel)")
    parser.add_argument("--state-topic", default="controller_state",
                        help="the controller's internals (stamp, v_cmd, w_cmd columns)")
    parser.add_argument("--cmd-source", choices=("auto", "controller_state", "cmd_vel"),
                        default="auto", help="commands from controller_state (exact control "
                                             "instants; auto: when present) or --cmd-topic")
    parser.add_argument("--trajectory", help="reference from the core instead of the bag "
                                             "(C1, C2, circle, figure8, line, or a .csv)")
    parser.add_argument("--start", type=float, default=None,
                        help="bag time (s) at which --trajectory starts (default: first odometry)")
    parser.add_argument("--origin", type=pose, default=(0.0, 0.0, 0.0), metavar="X,Y,THETA",
                        help="pose at which --trajectory starts (default 0,0,0)")
    parser.add_argument("--trajectory-param", type=name_value, action="append", default=[],
                        metavar="NAME=VALUE", help="trajectory option, e.g. v=0.8 (repeatable)")
    parser.add_argument("--steady-window", type=float, default=STEADY_WINDOW_S,
                        help="seconds at the end for the steady-state RMS "
                             f"(default {STEADY_WINDOW_S:g})")
    parser.add_argument("--json", action="store_true",
                        help='print {"runs": [{"bag": ..., "e_rms": ..., ...}]}')
    parser.add_argument("--plots", metavar="DIR", help="write PNG figures (errors, path, commands)")


def run(args) -> int:
    if not args.steady_window > 0:
        raise DwmrError(f"--steady-window must be > 0, got {args.steady_window}")
    results, runs, errors = [], [], []
    for path in args.bags:
        try:
            r = load_run(path, odom_topic=args.odom_topic, reference_topic=args.reference_topic,
                         cmd_topic=args.cmd_topic, trajectory=args.trajectory, start=args.start,
                         origin=args.origin, trajectory_params=dict(args.trajectory_param),
                         state_topic=args.state_topic, cmd_source=args.cmd_source)
        except DwmrError as err:
            errors.append({"bag": path, "error": str(err)})
            print(f"dwmr eval: error: {err}", file=sys.stderr)
            continue
        for w in r.warnings:
            print(f"dwmr eval: warning: {w}", file=sys.stderr)
        res = {"bag": path, **metrics_of(r, steady_window=args.steady_window),
               "odom_topic": r.odom_topic, "reference": r.reference, "cmd_topic": r.cmd_topic,
               "start_ns": r.t0_ns, "truncated": r.truncated, "warnings": list(r.warnings)}
        results.append(res)
        runs.append(r)
    labels = _labels([r["bag"] for r in results])
    if args.plots and runs:
        from dwmr_stsmc.analysis.plotting import plot_comparison, plot_run

        out = Path(args.plots)
        written = []
        for r, label in zip(runs, labels, strict=True):
            written += plot_run(r, out, label=label)
        if len(runs) > 1:
            written.append(plot_comparison(runs, out, labels=labels))
        if not args.json:
            print(f"plots: {', '.join(str(p) for p in written)}", file=sys.stderr)
    if args.json:
        doc = {"runs": results}
        if errors:
            doc["errors"] = errors
        print(dumps(doc, indent=2))
    elif results:
        print(format_table(results, labels))
    return 1 if errors else 0
