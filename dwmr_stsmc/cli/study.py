"""``dwmr study [STUDY.yaml] [options]``: a Monte Carlo study of the controllers on sampled
robots, from a study file and the command line; what runs and what it writes:
:mod:`dwmr_stsmc.analysis.study`."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from dwmr_stsmc.analysis.batch_pool import MAX_CHUNK
from dwmr_stsmc.analysis.strict_json import dumps
from dwmr_stsmc.analysis.study import run_study
from dwmr_stsmc.analysis.study.parse import (
    parse_variant,
    parse_vary,
    spec_from_mapping,
    world_pairs,
)
from dwmr_stsmc.analysis.study.spec import ENGINES, StudySpec
from dwmr_stsmc.cli.options import add_settings_argument, read_yaml, settings_from_args
from dwmr_stsmc.core.errors import ConfigError
from dwmr_stsmc.core.plant import PROFILES


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", nargs="?", metavar="STUDY.yaml",
                        help="a study file (the keys below; DIR/study.yaml of a study "
                             "reruns it); options given here override it")
    parser.add_argument("--trajectory", action="append", metavar="NAME",
                        help="C1, C2, figure8, ... (repeatable; default: C1 and C2)")
    parser.add_argument("--controller", action="append", metavar="[LABEL=]KIND[:NAME=VALUE]",
                        help="a controller variant (repeatable; default: stsmc and fosmc_bl): "
                             "stsmc, fosmc_bl:eps_v=0:eps_w=0, stsmc:ff=none (ff: the kind's "
                             "feed-forward option), tuned=stsmc:a_v=1.2")
    parser.add_argument("--runs", type=int, default=None,
                        help="sampled robots (per cell of the grids; default 100)")
    parser.add_argument("--duration", type=float, default=None, help="s per run (60)")
    parser.add_argument("--seed", type=int, default=None, help="seed of the sampling (0)")
    parser.add_argument("--profile", default=None, choices=tuple(PROFILES),
                        help="uncertainty profile the fields start from (nominal)")
    parser.add_argument("--vary", action="append", default=[], metavar="NAME=LO:HI|a,b,c",
                        help="sample NAME uniformly on [LO, HI), or run it on a grid "
                             "(repeatable; grids multiply)")
    add_settings_argument(parser)
    parser.add_argument("--engine", default=None, choices=ENGINES,
                        help="batch (default) or scalar (the closed loop one run at a time: "
                             "slow, the same rows)")
    parser.add_argument("--plant", default=None,
                        help="the robot the runs drive: emulated (default) or mujoco (one "
                             "run a task)")
    parser.add_argument("--world", default=None, metavar="FILE",
                        help="with --plant mujoco: the floor, a YAML file of World fields "
                             "(or world: in the study file)")
    parser.add_argument("--chunk", type=int, default=None,
                        help=f"runs per task (default: {MAX_CHUNK}, or half a smaller study)")
    parser.add_argument("--workers", type=int, default=None,
                        help="local processes (default: the CPUs)")
    parser.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                        help="run the chunks on this Dask cluster instead")
    parser.add_argument("--out", default=None, metavar="DIR", help="output folder")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace another study in DIR (the same study resumes without it)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument("--plots", action=argparse.BooleanOptionalAction, default=True,
                        help="write the PNG plots and report.md (default: on)")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")


def spec_from_args(args: argparse.Namespace) -> tuple[StudySpec, Path]:
    """The study and its output folder from the command line (and the study file)."""
    doc, base = {}, Path.cwd()
    if args.file:
        doc = read_yaml(args.file, "study file")
        if not isinstance(doc, dict):
            raise ConfigError(f"study file {args.file}: a study file is a mapping")
        base = Path(args.file).resolve().parent
    doc = dict(doc)
    out = args.out or (str(base / doc["out"]) if isinstance(doc.get("out"), str) else None)
    params_file = doc.pop("params_file", None)
    doc.pop("out", None)
    spec = spec_from_mapping(doc, source=f"study file {args.file}" if args.file else "study")
    changes: dict = {}
    if args.trajectory:
        changes["trajectories"] = tuple(args.trajectory)
    if args.controller:
        changes["controllers"] = tuple(parse_variant(c) for c in args.controller)
    for name in ("runs", "duration", "seed", "profile", "engine", "chunk", "plant"):
        value = getattr(args, name)
        if value is not None:
            changes[name] = value
    if args.world:
        changes["world"] = world_pairs(read_yaml(args.world, "world file"),
                                       f"world file {args.world}")
    if args.vary:
        given = {v.name: v for v in spec.vary}
        for text in args.vary:
            v = parse_vary(text)
            given[v.name] = v
        changes["vary"] = tuple(given.values())
    if params_file and not getattr(args, "params_file", None):
        args.params_file = str(base / params_file)
    settings = {**dict(spec.settings), **settings_from_args(args)}
    changes["settings"] = tuple(settings.items())
    spec = replace(spec, **changes)
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {args.workers}")
    if out is None:
        raise ConfigError("--out DIR is needed (or out: in the study file)")
    return spec, Path(out)


def format_summary(summary: dict) -> str:
    from dwmr_stsmc.analysis.study.report import summary_table

    head = (f"{summary['rows']} runs ({summary['runs']} robots x "
            f"{len(summary['controllers'])} controllers x {len(summary['trajectories'])} "
            f"trajectories) in {summary['wall_s']:.1f} s on {summary['backend']}, "
            f"engine {summary['engine']}; {summary['chunks']['kept']} of "
            f"{summary['chunks']['total']} chunks kept from before")
    return head + "\n\n" + summary_table(summary)


def run(args: argparse.Namespace) -> int:
    spec, out = spec_from_args(args)
    argv = ["dwmr", *sys.argv[1:]]
    summary = run_study(spec, out, workers=args.workers, scheduler=args.scheduler,
                        progress=None if args.quiet else sys.stderr, plots=args.plots,
                        argv=argv, overwrite=args.overwrite)
    if args.json:
        print(dumps(summary, indent=2))
    else:
        print(format_summary(summary))
        print(f"\n{out}: runs.csv, summary.json" + (", report.md, plots" if args.plots else ""))
    return 0
