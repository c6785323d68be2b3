"""``dwmr tune [options] --out DIR``: an Optuna search of a controller's gains against
sampled robots; the objective, the pruning by condition (26) and what it writes:
:mod:`dwmr_stsmc.analysis.tune`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dwmr_stsmc.analysis.strict_json import dumps
from dwmr_stsmc.analysis.study.parse import parse_vary
from dwmr_stsmc.analysis.tune import DEFAULT_WEIGHT, tune
from dwmr_stsmc.cli.options import add_settings_argument, settings_from_args
from dwmr_stsmc.core.plant import PROFILES


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--trajectory", default="C2", help="C1, C2, figure8, ... (C2)")
    parser.add_argument("--controller", default="stsmc",
                        help="stsmc, fosmc_bl or kanayama (stsmc)")
    parser.add_argument("--trials", type=int, default=200,
                        help="finished trials in the study, pruned ones included (200)")
    parser.add_argument("--runs-per-trial", type=int, default=32,
                        help="validation robots, the same for every trial (32)")
    parser.add_argument("--vary", action="append", default=[], metavar="NAME=LO:HI|a,b,c",
                        help="sample the validation robots (as dwmr study)")
    add_settings_argument(parser)
    parser.add_argument("--profile", default="nominal", choices=tuple(PROFILES))
    parser.add_argument("--duration", type=float, default=60.0, help="s per run (60)")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the validation robots and of the sampler (0)")
    parser.add_argument("--weight", type=float, default=DEFAULT_WEIGHT,
                        help="m of objective per m/s^2 of median chattering (1e-3)")
    parser.add_argument("--parallel", type=int, default=8,
                        help="trials asked and run at a time (8)")
    parser.add_argument("--compare-runs", type=int, default=1000,
                        help="fresh robots for the tuned-vs-paper study (1000; 0: none)")
    parser.add_argument("--workers", type=int, default=None, help="local processes")
    parser.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                        help="run the trials on this Dask cluster")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace another search in DIR (the same one continues without it)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")


def run(args: argparse.Namespace) -> int:
    settings = settings_from_args(args)
    vary = tuple(parse_vary(text) for text in args.vary)
    summary = tune(trajectory=args.trajectory, kind=args.controller, trials=args.trials,
                   runs_per_trial=args.runs_per_trial, out=Path(args.out), vary=vary,
                   settings=tuple(settings.items()), profile=args.profile,
                   duration=args.duration, seed=args.seed, weight=args.weight,
                   parallel=args.parallel, workers=args.workers, scheduler=args.scheduler,
                   compare_runs=args.compare_runs, overwrite=args.overwrite,
                   progress=None if args.quiet else sys.stderr)
    if args.json:
        print(dumps(summary, indent=2))
        return 0
    best = summary["best"]
    print(f"{summary['complete']} trials run, {summary['pruned']} pruned by (26), "
          f"{summary['wall_s']:.1f} s on {summary['backend']}")
    print(f"best: trial {best['number']}, objective {best['value']:.4g} m (p95 e_rms "
          f"{best['e_rms_p95']:.4g} m, median chattering {best['chatter_median']:.4g})")
    print("  " + ", ".join(f"{k} = {v:.4g}" for k, v in best["params"].items()))
    paper = summary.get("paper")
    if paper and paper.get("value") is not None:
        print(f"paper's gains (trial {paper['number']}): objective {paper['value']:.4g} m "
              f"(p95 e_rms {paper['e_rms_p95']:.4g} m)")
    if "compare" in summary:
        c = summary["compare"]
        print(f"on {c['runs']} fresh robots (seed {c['seed']}), median / p95 / max e_rms:")
        for label in ("paper", "tuned"):
            e = c[label]["e_rms"]
            print(f"  {label:6s} {e['median']:.3g} / {e['p95']:.3g} / {e['max']:.3g} m, "
                  f"median tv_w {c[label]['tv_w']['median']:.3g}, diverged "
                  f"{c[label]['diverged']}")
    print(f"{args.out}/gains.yaml written")
    return 0
