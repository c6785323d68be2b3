"""``dwmr bench {core,ros,eval,study} [--json] [options]``: benchmarks that print figures.

Each benchmark is a module of ``dwmr_stsmc.tools`` (``bench_core``, ``bench_ros``,
``bench_eval``, ``bench_study``) with ``run_bench(args) -> dict`` and, optionally, ``add_arguments(parser)``
for its own options. The module is imported only when its benchmark runs, so ``dwmr``
starts fast and a benchmark's dependencies load only for it.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math

from dwmr_stsmc.core.errors import DwmrError

BENCHES = {"core": ("core", "one controller step and the offline closed loop, no ROS"),
           "ros": ("ros", "controller loop timing, cmd_vel transport, lockstep speed"),
           "eval": ("eval", "evaluating a one-hour recording; the recorder's load"),
           "study": ("study", "the batch engine on 1,000 Monte Carlo runs against the "
                                    "scalar core")}


class BenchError(DwmrError, RuntimeError):
    """A benchmark is missing or failed."""


def check_options(*, positive: dict | None = None, non_negative: dict | None = None) -> None:
    """:class:`BenchError` (one line) unless each value of ``positive`` is a finite number
    > 0 and each of ``non_negative`` one >= 0; keys are the options' names."""
    for values, low, word in ((positive or {}, 0.0, ">"), (non_negative or {}, 0.0, ">=")):
        for name, value in values.items():
            ok = math.isfinite(value) and (value > low if word == ">" else value >= low)
            if not ok:
                raise BenchError(f"--{name.replace('_', '-')} must be finite and {word} 0, "
                                 f"got {value}")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bench", choices=tuple(BENCHES), help="which benchmark")
    parser.add_argument("options", nargs=argparse.REMAINDER,
                        help="--json, and the benchmark's own options (see "
                             "`dwmr bench NAME --help`)")


def _load(name: str):
    module_name, _ = BENCHES[name]
    try:
        return importlib.import_module(f"dwmr_stsmc.cli.bench.{module_name}")
    except ModuleNotFoundError as err:
        if err.name != f"dwmr_stsmc.cli.bench.{module_name}":
            raise
        raise BenchError(f"benchmark {name!r} is not installed ({module_name})") from err


def _format(value) -> str:
    if isinstance(value, float):
        return f"{value:.4g}" if math.isfinite(value) else str(value)
    if isinstance(value, dict):
        return ", ".join(f"{k} {_format(v)}" for k, v in value.items())
    return str(value)


def run(args: argparse.Namespace) -> int:
    module = _load(args.bench)
    parser = argparse.ArgumentParser(prog=f"dwmr bench {args.bench}",
                                     description=BENCHES[args.bench][1])
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    if hasattr(module, "add_arguments"):
        module.add_arguments(parser)
    options = parser.parse_args(args.options)
    result = module.run_bench(options)
    if options.json:
        print(json.dumps(result, indent=2, default=float))
    else:
        width = max(len(k) for k in result) if result else 0
        for key, value in result.items():
            print(f"{key:{width}s}  {_format(value)}")
    return 0
