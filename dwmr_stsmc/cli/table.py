"""``dwmr table``: the paper's Table 1 reproduced with the offline closed loop.

Runs C1 and C2 with FOSMC-BL and STSMC at the paper's gains under a profile (nominal and
harsh by default), prints them beside the paper's values with ratio columns, and reports
STSMC in the textbook form (the printed law (25) without this package's options) too.
``--plant mujoco`` runs the same table on the Powerbot in MuJoCo (``plants/mujoco.py``,
``--world FILE`` its floor) and prints it beside the emulation's and the paper's.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import asdict

from dwmr_stsmc.analysis.strict_json import dumps
from dwmr_stsmc.cli.options import add_settings_argument, settings_from_args
from dwmr_stsmc.core import paper
from dwmr_stsmc.core.controllers import PARAMETERS, TEXTBOOK_OPTIONS
from dwmr_stsmc.core.errors import ConfigError
from dwmr_stsmc.core.plant import PROFILES
from dwmr_stsmc.core.run_config import RunConfig
from dwmr_stsmc.plants import check_plant
from dwmr_stsmc.plants import run as run_on

VARIABLES = (("e_rms", "e (m)"), ("theta_rms", "theta_e (rad)"))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--duration", type=float, default=60.0, help="seconds per run (60)")
    parser.add_argument("--profile", action="append", choices=sorted(PROFILES),
                        help="uncertainty profile(s); default: nominal and harsh")
    parser.add_argument("--plant", default="emulated",
                        help="the robot the runs drive: emulated (the default) or mujoco, "
                             "printed beside the emulated one")
    parser.add_argument("--world", default=None, metavar="FILE",
                        help="the MuJoCo plant's floor: a YAML file of World fields "
                             "(friction, ramp, bump, patch); a flat floor by default")
    add_settings_argument(parser)


def table1(profile: str = "nominal", duration: float = 60.0, settings=None,
           plant: str = "emulated", world=None) -> dict:
    """``{"C1": {"fosmc_bl": metrics, "stsmc": metrics, "stsmc_textbook": metrics}, "C2": ...}``
    with ``settings`` (fields by name, :func:`dwmr_stsmc.core.run_config.parse_settings`), on
    ``plant`` (:data:`dwmr_stsmc.plants.PLANTS`; ``world`` the MuJoCo plant's floor)."""
    out = {}
    settings = dict(settings or {})
    for traj in paper.TRAJECTORIES:
        row = {kind: run_on(RunConfig.of(traj, kind, profile, duration, settings=settings),
                            plant, world).metrics
               for kind in paper.CONTROLLERS}
        textbook = {"trajectory.ramp_in": False,
                    **{f"controller.{k}": v for k, v in TEXTBOOK_OPTIONS.items()}, **settings}
        row["stsmc_textbook"] = run_on(RunConfig.of(traj, "stsmc", profile, duration,
                                                    settings=textbook), plant, world).metrics
        out[traj] = row
    return out


def format_table1(title: str, columns, *, trajectories=paper.TRAJECTORIES) -> str:
    """Table 1's layout: a row per trajectory and variable (``e``, ``theta_e``), and
    ``columns`` of ``(header, width, cell)``, ``cell(traj, key) -> str`` (``key`` one of
    ``e_rms``, ``theta_rms``). The one printer of the paper's table for every command."""
    head = f"{'traj':4} {'variable':13} " + " ".join(f"{h:>{w}}" for h, w, _ in columns)
    lines = [title, head, "-" * len(head)]
    for traj in trajectories:
        for key, label in VARIABLES:
            lines.append(f"{traj:4} {label:13} " + " ".join(cell(traj, key)
                                                             for _, _, cell in columns))
    return "\n".join(lines)


def paper_column(kind: str, tag: str, width: int, fmt: str):
    """The paper's real-robot figure of ``kind`` as a :func:`format_table1` column."""
    def cell(traj, key):
        return f"{paper.TABLE1[traj][kind][key]:{width}{fmt}}"

    return f"paper {tag}", width, cell


def format_table(result: dict, title: str) -> str:
    """``dwmr table``'s columns: paper and simulation per controller, their ratios, the
    ratio FOSMC-BL / STSMC and the textbook STSMC."""
    def sim(kind, fmt, width=9):
        return lambda traj, key: f"{result[traj][kind][key]:{width}{fmt}}"

    def ratio(kind, fmt):
        return lambda traj, key: f"{result[traj][kind][key] / paper.TABLE1[traj][kind][key]:6{fmt}}"

    def bl_over_st(traj, key):
        return f"{_ratio(result[traj]['fosmc_bl'][key], result[traj]['stsmc'][key]):7.0f}"

    return format_table1(title, [
        paper_column("fosmc_bl", "BL", 9, ".4g"), ("sim BL", 9, sim("fosmc_bl", ".4g")),
        ("ratio", 6, ratio("fosmc_bl", ".2f")),
        paper_column("stsmc", "ST", 9, ".3g"), ("sim ST", 9, sim("stsmc", ".3g")),
        ("ratio", 6, ratio("stsmc", ".3f")),
        ("BL/ST", 7, bl_over_st),
        ("textbook ST", 11, sim("stsmc_textbook", ".3g", 11)),
    ])


def format_plants(emulated: dict, other: dict, plant: str, title: str) -> str:
    """Table 1 on two plants: per controller the paper's figure, the emulation's, ``plant``'s
    and the ratio of ``plant``'s to the emulation's; then ``plant``'s textbook STSMC."""
    def sim(result, kind, width=9):
        return lambda traj, key: f"{result[traj][kind][key]:{width}.4g}"

    def ratio(kind):
        return lambda traj, key: (
            f"{_ratio(other[traj][kind][key], emulated[traj][kind][key]):8.3g}")

    columns = []
    for kind, tag in (("fosmc_bl", "BL"), ("stsmc", "ST")):
        columns += [paper_column(kind, tag, 9, ".4g"), (f"emu {tag}", 9, sim(emulated, kind)),
                    (f"{plant[:3]} {tag}", 9, sim(other, kind)),
                    (f"{plant[:3]}/emu", 8, ratio(kind))]
    columns.append((f"{plant[:3]} textbook ST", 15, sim(other, "stsmc_textbook", 15)))
    drift = "; ".join(f"{traj} {kind} {other[traj][kind]['odom_drift_m']:.3g} m "
                      f"{other[traj][kind]['odom_drift_rad']:.3g} rad"
                      for traj in paper.TRAJECTORIES for kind in paper.CONTROLLERS)
    return (format_table1(title, columns)
            + f"\nodometry's drift from the truth at the end ({plant}): {drift}")


def _ratio(a: float, b: float) -> float:
    return a / b if b > 0 else math.inf


def options_note() -> str:
    ff = PARAMETERS["feedforward"].default
    init = PARAMETERS["integral_init"].default
    return (f"STSMC options (package defaults): feedforward={ff}, integral_init={init}, "
            "reference ramp-in on (0.5 m/s^2); textbook ST: feedforward=none, "
            "integral_init=zero, no ramp-in. Ratios: sim / paper; BL/ST: FOSMC-BL / STSMC.")


def run(args: argparse.Namespace) -> int:
    profiles = args.profile or ["nominal", "harsh"]
    if not (args.duration > 0 and math.isfinite(args.duration)):
        raise ConfigError(f"--duration must be finite and > 0, got {args.duration}")
    plant = check_plant(args.plant)
    world = None
    if args.world is not None:
        if plant != "mujoco":
            raise ConfigError("--world needs --plant mujoco")
        from dwmr_stsmc.plants.mujoco import load_world

        world = load_world(args.world)
    settings = settings_from_args(args)
    if plant != "emulated":
        return _run_plant(args, profiles, settings, plant, world)
    results = {name: table1(name, args.duration, settings) for name in profiles}
    if args.json:
        first = results[profiles[0]]
        payload = {traj: first[traj] for traj in paper.TRAJECTORIES}
        payload["profile"] = profiles[0]
        payload["profiles"] = results
        payload["paper"] = paper.TABLE1
        payload["options"] = {"feedforward": PARAMETERS["feedforward"].default,
                              "integral_init": PARAMETERS["integral_init"].default,
                              "ramp_in": True, "duration_s": args.duration,
                              "settings": settings}
        print(dumps(payload, indent=2))
        return 0
    changed = "".join(f", {k}={v}" for k, v in settings.items())
    for name in profiles:
        print(format_table(results[name], f"Table 1, simulated Powerbot, profile '{name}', "
                                          f"{args.duration:g} s per run{changed}"))
        print()
    print(options_note())
    return 0


def _run_plant(args, profiles, settings, plant: str, world) -> int:
    """``dwmr table --plant NAME``: each profile on ``plant`` and on the emulation."""
    other = {name: table1(name, args.duration, settings, plant, world) for name in profiles}
    emulated = {name: table1(name, args.duration, settings) for name in profiles}
    if args.json:
        payload = {"plant": plant, "world": None if world is None else asdict(world),
                   "profiles": other, "emulated": emulated, "paper": paper.TABLE1,
                   "options": {"duration_s": args.duration, "settings": settings}}
        print(dumps(payload, indent=2))
        return 0
    changed = "".join(f", {k}={v}" for k, v in settings.items())
    floor = "flat floor" if world is None else f"world {args.world}"
    for name in profiles:
        print(format_plants(emulated[name], other[name], plant,
                            f"Table 1 on the {plant} plant ({floor}) beside the emulated one, "
                            f"profile '{name}', {args.duration:g} s per run{changed}"))
        print()
    print(options_note() + f" {plant[:3]}/emu: the {plant} plant's figure / the emulation's.")
    return 0
