"""``dwmr bench {core,ros,eval,study} [--json] [options]``: benchmarks that print figures.

Each benchmark is a nested subcommand (:data:`SUBCOMMANDS`, read by ``dwmr_stsmc.cli.main``
like its own registry) and a module of this package with ``add_arguments(parser)``,
``run_bench(args) -> dict`` and ``run(args)``, which prints the figures
(:func:`report`). Only the module of the benchmark named on the command line is imported,
so ``dwmr bench --help`` lists them all and a benchmark's dependencies load only for it.
"""

from __future__ import annotations

import argparse
import math

from dwmr_stsmc.analysis.strict_json import dumps
from dwmr_stsmc.core.errors import DwmrError

# (benchmark, module, one-line help)
SUBCOMMANDS = (
    ("core", "dwmr_stsmc.cli.bench.core",
     "one controller step and the offline closed loop, no ROS"),
    ("ros", "dwmr_stsmc.cli.bench.ros",
     "controller loop timing, cmd_vel transport, lockstep speed"),
    ("eval", "dwmr_stsmc.cli.bench.eval", "evaluating a one-hour recording; the recorder's load"),
    ("study", "dwmr_stsmc.cli.bench.study",
     "the batch engine on 1,000 Monte Carlo runs against the scalar core"),
)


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


def add_json_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")


def _format(value) -> str:
    if isinstance(value, float):
        return f"{value:.4g}" if math.isfinite(value) else str(value)
    if isinstance(value, dict):
        return ", ".join(f"{k} {_format(v)}" for k, v in value.items())
    return str(value)


def report(result: dict, as_json: bool) -> int:
    """A benchmark's figures on stdout: one ``name  value`` line each, or JSON."""
    if as_json:
        print(dumps(result, indent=2))
    else:
        width = max(len(k) for k in result) if result else 0
        for key, value in result.items():
            print(f"{key:{width}s}  {_format(value)}")
    return 0
