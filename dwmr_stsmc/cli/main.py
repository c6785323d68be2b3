"""The ``dwmr`` command: one entry point, a subcommand per tool.

Each subcommand is a module with ``add_arguments(parser)`` and ``run(args) -> int`` (what
tests call). The registry below names the module; it is imported only when its command
runs (or prints its own ``--help``), so ``dwmr --help`` and every command start without
the others' libraries. ``main()`` only parses, dispatches, and maps known errors to a
one-line message and exit code 1 (evo's ``cli/entry_points.py``).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from dwmr_stsmc import __version__
from dwmr_stsmc.core.errors import DwmrError

# (subcommand, module, one-line help)
SUBCOMMANDS = (
    ("table", "dwmr_stsmc.cli.table",
     "reproduce the paper's Table 1 with the offline closed loop"),
    ("fields", "dwmr_stsmc.cli.fields",
     "list the fields of a run that --set sets, with defaults and ranges"),
    ("gains", "dwmr_stsmc.cli.gains",
     "check STSMC gains against condition (26) on a trajectory"),
    ("timeparam", "dwmr_stsmc.cli.timeparam",
     "time-parameterise an untimed path (a CSV of x,y) within limits"),
    ("experiment", "dwmr_stsmc.cli.experiment",
     "run the paper's experiments through ROS, record, evaluate"),
    ("eval", "dwmr_stsmc.cli.eval", "RMS table and plots from recorded bags"),
    ("replay", "dwmr_stsmc.cli.replay",
     "feed a bag's odometry and reference through a controller, offline or (--node) "
     "through the controller node in lockstep"),
    ("play", "dwmr_stsmc.cli.play",
     "publish a bag's messages over DDS with their timing (ros2 bag play)"),
    ("repair", "dwmr_stsmc.cli.repair", "make a bag whole again after its recorder was killed"),
    ("bench", "dwmr_stsmc.cli.bench", "benchmarks that print figures (core, ros, eval, study)"),
    ("study", "dwmr_stsmc.cli.study",
     "Monte Carlo study of the controllers on sampled robots"),
    ("tune", "dwmr_stsmc.cli.tune",
     "search a controller's gains with Optuna against sampled robots"),
)


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser of ``dwmr`` for the command line ``argv``: every subcommand listed with its
    help line, and only the one that ``argv`` names built (its module imported), nested
    registries (``bench``) likewise."""
    parser = argparse.ArgumentParser(
        prog="dwmr", description="STSMC tracking of a Powerbot: the paper's Table 1, "
        "experiments through ROS 2, evaluation of recorded bags, benchmarks.")
    parser.add_argument("--version", action="version", version=f"dwmr_stsmc {__version__}")
    _add_subcommands(parser, SUBCOMMANDS, list(argv or []), "command")
    return parser


def _add_subcommands(parser: argparse.ArgumentParser, registry, argv: list[str],
                     dest: str) -> None:
    sub = parser.add_subparsers(dest=dest, metavar=dest.upper(), required=True)
    # The subcommand named: the first word that is not an option (no level has an option
    # that takes a value before its subcommand).
    chosen = next((i for i, a in enumerate(argv) if not a.startswith("-")), None)
    name_chosen = argv[chosen] if chosen is not None else None
    for name, module_name, help_text in registry:
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name != name_chosen:
            continue
        module = importlib.import_module(module_name)
        nested = getattr(module, "SUBCOMMANDS", None)
        if nested:
            _add_subcommands(p, nested, argv[chosen + 1:], name)
        else:
            module.add_arguments(p)
            p.set_defaults(func=module.run)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv)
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


def console() -> None:
    """The ``dwmr`` executable: :func:`main`, then the process ends. A probe whose close was
    left behind (a deadlock inside Fast DDS: ``dwmr_stsmc.ros.probe.Probe.close``) would
    hold the interpreter's exit for ever; then the process ends at once, its output
    flushed, with the command's exit code."""
    code = main()
    probe = sys.modules.get("dwmr_stsmc.ros.probe")
    if probe is not None and probe.ABANDONED:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    console()
