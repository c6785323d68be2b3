"""``dwmr timeparam``: an untimed path (a CSV of x,y) as timed waypoints.

Reads ``PATH.csv`` (rows of ``x,y``, or a header naming ``x``, ``y`` and optionally
``theta``), time-parameterises it (:mod:`dwmr_stsmc.core.timeparam`) within the limits
given, and prints the timed waypoints as CSV with the header ``t,x,y,theta,v,w``, each
number the shortest text that reads back as the same float, so the limits hold as well
when recomputed from the file (``--out`` writes them to a file, and refuses one that exists
unless ``--overwrite``), or with ``--json`` ``{"duration": s, "samples": [[t, x, y, theta,
v, w], ...]}``. Samples are at most ``--sample-period`` (20 ms) apart, with one at every
change of phase of the profile and one at the end, where the robot is at rest on the last
point. What was dropped or lowered (duplicate points, a start speed) is one ``note:`` line
each on stderr. ``--plot FILE.png`` draws the path and the profile.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from dwmr_stsmc.analysis.strict_json import dumps
from dwmr_stsmc.core.errors import ConfigError
from dwmr_stsmc.core.params import coerce
from dwmr_stsmc.core.timed_path import MAX_POSES, sample_times
from dwmr_stsmc.core.timeparam import TIMEPARAM_PARAMETERS, Limits, load_path
from dwmr_stsmc.core.trajectories import sample_many

MAX_SAMPLE_PERIOD = 0.02   # s: the samples are at most this far apart
COLUMNS = ("t", "x", "y", "theta", "v", "w")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", metavar="PATH.csv", help="untimed path: rows of x,y (a header "
                        "naming x, y and optionally theta is allowed)")
    for name, spec in TIMEPARAM_PARAMETERS.items():
        parser.add_argument(f"--{name.replace('_', '-')}", dest=name, type=float,
                            default=spec.default, metavar="X",
                            help=f"{spec.description} (default {spec.default:g})")
    parser.add_argument("--sample-period", type=float, default=MAX_SAMPLE_PERIOD, metavar="S",
                        help="time between samples, s (at most 0.02)")
    out = parser.add_mutually_exclusive_group()
    out.add_argument("--json", action="store_true", help="print {duration, samples} as JSON")
    out.add_argument("--out", metavar="FILE.csv", help="write the timed CSV to FILE.csv (one "
                     "that exists is refused unless --overwrite)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    parser.add_argument("--plot", metavar="FILE.png", help="also draw the path and its profile")


def timed_samples(traj, sample_period: float = MAX_SAMPLE_PERIOD) -> np.ndarray:
    """``(n, 6)`` rows ``t, x, y, theta, v, w`` of ``traj``, at most ``sample_period`` apart;
    a :class:`ConfigError`, before anything of that size is allocated, for more samples than
    a reference path holds (``MAX_POSES``)."""
    count = traj.duration / sample_period if sample_period > 0.0 else math.inf
    if not count <= MAX_POSES:
        raise ConfigError(f"{traj.duration:.6g} s at one sample every {sample_period:g} s is "
                          f"{count:.3g} samples, more than {MAX_POSES}")
    times = sample_times(traj, horizon=traj.duration, sample_period=sample_period) * 1e-9
    rows = sample_many(traj, traj.start + times)
    rows[:, 0] = times
    return rows[:, :6]


def run(args: argparse.Namespace) -> int:
    values = {name: coerce(f"--{name.replace('_', '-')}", spec, getattr(args, name))
              for name, spec in TIMEPARAM_PARAMETERS.items()}
    period = args.sample_period
    if not (0.0 < period <= MAX_SAMPLE_PERIOD):
        raise ConfigError(f"--sample-period must be in (0, {MAX_SAMPLE_PERIOD}], got {period!r}")
    if args.out and not args.overwrite and Path(args.out).exists():
        raise ConfigError(f"{args.out} exists: pass --overwrite to replace it, or choose "
                          "another --out")
    traj = load_path(args.path, Limits.of(values), corner_tolerance=values["corner_tolerance"])
    for note in traj.notes:
        print(f"dwmr timeparam: note: {note}", file=sys.stderr)
    rows = timed_samples(traj, period)
    if args.plot:
        from dwmr_stsmc.analysis.plotting import plot_timed_path

        plot_timed_path(rows, Path(args.plot), title=f"{Path(args.path).name}: "
                        f"{traj.duration:.2f} s, {traj.length:.2f} m, {traj.cusps} cusp(s)")
    if args.json:
        print(dumps({"duration": traj.duration, "samples": rows.tolist()}))
        return 0
    # repr: the shortest text that reads back as the same float (samples can be microseconds
    # apart at times of hundreds of seconds, so fewer digits break the limits between them).
    text = ",".join(COLUMNS) + "\n" + "\n".join(",".join(map(repr, row))
                                                for row in rows.tolist()) + "\n"
    if args.out:
        Path(args.out).write_text(text)
        print(f"dwmr timeparam: {len(rows)} samples over {traj.duration:.3f} s "
              f"({traj.length:.2f} m, {traj.cusps} cusp(s)) written to {args.out}",
              file=sys.stderr)
    else:
        sys.stdout.write(text)
    return 0


__all__ = ["add_arguments", "run", "timed_samples"]
