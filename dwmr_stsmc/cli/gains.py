"""``dwmr gains``: does a set of STSMC gains satisfy condition (26) on a trajectory?

Estimates the bounds (24) over the trajectory and an error envelope, then prints, per
channel, C, Psi_m, Psi_M, whether (a, b) satisfy (26), and the smallest admissible gains.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from dwmr_stsmc.analysis.strict_json import dumps
from dwmr_stsmc.core.controllers import PARAMETERS, validate_params
from dwmr_stsmc.core.errors import ConfigError
from dwmr_stsmc.core.gains import Envelope, check_gains, estimate_bounds
from dwmr_stsmc.core.trajectories import SHAPES, make_trajectory


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--trajectory", default="C1", help=f"one of {', '.join(SHAPES)}")
    parser.add_argument("--no-ramp-in", action="store_true", help="bounds without the ramp-in")
    parser.add_argument("--from", dest="t_from", type=float, default=0.0,
                        help="start of the time window, s (e.g. after the transient)")
    parser.add_argument("--to", dest="t_to", type=float, default=60.0, help="end of the window, s")
    for name in ("k1", "k2", "k3", "a_v", "b_v", "a_w", "b_w"):
        parser.add_argument(f"--{name}", type=float, default=PARAMETERS[name].default,
                            help=PARAMETERS[name].description)
    env = Envelope()
    for field in ("x_e", "y_e", "theta_e", "wc_dot"):
        parser.add_argument(f"--{field.replace('_', '-')}", dest=field, type=float,
                            default=getattr(env, field), help=f"envelope bound on |{field}|")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def _check(args: argparse.Namespace) -> None:
    """One-line errors for values the bounds (24) cannot be estimated from."""
    if not (math.isfinite(args.t_from) and math.isfinite(args.t_to)
            and 0.0 <= args.t_from < args.t_to):
        raise ConfigError(f"--from and --to need 0 <= from < to, got {args.t_from} and "
                          f"{args.t_to}")
    validate_params({name: getattr(args, name)
                     for name in ("k1", "k2", "k3", "a_v", "b_v", "a_w", "b_w")})
    for field in ("x_e", "y_e", "theta_e", "wc_dot"):
        value = getattr(args, field)
        if not (math.isfinite(value) and value >= 0.0):
            raise ConfigError(f"--{field.replace('_', '-')} must be finite and >= 0, "
                              f"got {value}")


def run(args: argparse.Namespace) -> int:
    _check(args)
    traj = make_trajectory(args.trajectory, ramp_in=not args.no_ramp_in)
    env = Envelope(x_e=args.x_e, y_e=args.y_e, theta_e=args.theta_e, wc_dot=args.wc_dot)
    vb, wb = estimate_bounds(traj, k1=args.k1, k2=args.k2, k3=args.k3, envelope=env,
                             times=np.arange(args.t_from, args.t_to, 0.05))
    result = check_gains(args.a_v, args.b_v, args.a_w, args.b_w, vb, wb)
    if args.json:
        print(dumps({ch: {"ok": c.ok, "a_min": c.a_min, "b_min": c.b_min,
                          "C": c.bounds.c, "psi_m": c.bounds.psi_m,
                          "psi_M": c.bounds.psi_max} for ch, c in result.items()}))
    else:
        for ch, c in result.items():
            a, b = (args.a_v, args.b_v) if ch == "v" else (args.a_w, args.b_w)
            verdict = "satisfies (26)" if c.ok else "does NOT satisfy (26)"
            print(f"{ch}: C = {c.bounds.c:.4g}, Psi_m = {c.bounds.psi_m:.4g}, "
                  f"Psi_M = {c.bounds.psi_max:.4g}; a = {a:g}, b = {b:g} {verdict}; "
                  f"smallest b > {c.b_min:.4g}, smallest a at this b = {c.a_min:.4g}")
    return 0 if all(c.ok for c in result.values()) else 3
