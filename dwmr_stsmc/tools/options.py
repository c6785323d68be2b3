"""Options the ``dwmr`` commands share: ``--set NAME=VALUE`` on the run configuration."""

from __future__ import annotations

import argparse

from dwmr_stsmc.core.experiment import parse_settings


def add_settings_argument(parser: argparse.ArgumentParser) -> None:
    """``--set NAME=VALUE`` (repeatable) and ``--param`` (its older spelling for the
    controller's parameters)."""
    parser.add_argument("--set", dest="settings", action="append", default=[],
                        metavar="NAME=VALUE",
                        help="set a field of the run configuration (repeatable): a plant "
                             "parameter (mass, torque_max, kp_v, ...), an uncertainty "
                             "(payload, odom_period, command_latency, ...), a trajectory "
                             "option (v, w, size, period, ramp_in), a controller gain (a_v, "
                             "k2, ...); `dwmr fields` lists every one with its range")
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                        help="a controller parameter, e.g. --param k2=5.0 (the same as "
                             "--set controller.NAME=VALUE)")


def settings_from_args(args: argparse.Namespace) -> dict:
    """The ``--set`` and ``--param`` fields by qualified name, each checked (one line)."""
    params = [text if text.startswith("controller.") else f"controller.{text}"
              for text in getattr(args, "param", [])]
    return parse_settings([*params, *getattr(args, "settings", [])])
