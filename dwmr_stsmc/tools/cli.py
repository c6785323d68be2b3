"""The ``dwmr`` command: one entry point, a subcommand per tool.

Each subcommand lives in a module of ``dwmr_stsmc.tools`` with ``add_arguments(parser)``
and ``run(args) -> int`` (what tests call). ``main()`` only parses, dispatches, and maps
known errors to a one-line message and exit code 1 (evo's ``cli/entry_points.py``).
"""

from __future__ import annotations

import argparse
import importlib
import sys

from dwmr_stsmc import __version__
from dwmr_stsmc.core.errors import DwmrError

# (subcommand, module, one-line help)
SUBCOMMANDS = (
    ("table", "table", "reproduce the paper's Table 1 with the offline closed loop"),
    ("fields", "fields", "list the fields of a run that --set sets, with defaults and ranges"),
    ("gains", "gains", "check STSMC gains against condition (26) on a trajectory"),
    ("timeparam", "timeparam", "time-parameterise an untimed path (a CSV of x,y) within limits"),
    ("experiment", "experiment", "run the paper's experiments through ROS, record, evaluate"),
    ("eval", "evaluate", "RMS table and plots from recorded bags"),
    ("replay", "replay", "feed a bag's odometry and reference through a controller, offline "
                         "or (--node) through the controller node in lockstep"),
    ("play", "play", "publish a bag's messages over DDS with their timing (ros2 bag play)"),
    ("repair", "repair", "make a bag whole again after its recorder was killed"),
    ("bench", "bench", "benchmarks that print figures (core, ros, eval, study)"),
    ("study", "study", "Monte Carlo study of the controllers on sampled robots"),
    ("tune", "tune", "search a controller's gains with Optuna against sampled robots"),
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dwmr", description="STSMC tracking of a Powerbot: the paper's Table 1, "
        "experiments through ROS 2, evaluation of recorded bags, benchmarks.")
    parser.add_argument("--version", action="version", version=f"dwmr_stsmc {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, module_name, help_text in SUBCOMMANDS:
        module = importlib.import_module(f"dwmr_stsmc.tools.{module_name}")
        p = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(p)
        p.set_defaults(func=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt as err:     # a study says what it kept
        print(f"dwmr {args.command}: {err}" if str(err) else "dwmr: interrupted",
              file=sys.stderr)
        return 130
    except BrokenPipeError:      # `dwmr fields | head`: the reader has what it wanted
        sys.stderr.close()
        return 0
    except (DwmrError, OSError) as err:
        text = " ".join(str(err).split())   # one line, whatever the layer below wrote
        print(f"dwmr {args.command}: error: {text}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
