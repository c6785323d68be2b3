"""Options the ``dwmr`` commands share: ``--set NAME=VALUE`` on the run configuration,
``--params-file FILE``, a controller node's parameter file (``dwmr tune``'s ``gains.yaml``,
``config/controller.yaml``) read as the same settings, and the option types (argparse
``type=``) several commands use."""

from __future__ import annotations

import argparse
import difflib
import math

from dwmr_stsmc.core.controllers import PARAMETERS
from dwmr_stsmc.core.errors import ConfigError
from dwmr_stsmc.core.params import coerce
from dwmr_stsmc.core.run_config import FIELDS, parse_settings

# Controller-node parameters that are fields of a run; the node's other parameters
# (topics, watchdogs, frames, the kind) do not change an offline run and are skipped.
NODE_RUN_FIELDS = {"period": "run.control_period", "predict_odometry": "run.predict"}
NODE_SECTION = "/controller"


def name_value(text: str) -> tuple[str, float]:
    """``NAME=NUMBER`` as ``(NAME, NUMBER)`` (``--param``, ``--trajectory-param``)."""
    key, _, value = text.partition("=")
    try:
        return key.strip(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected NAME=NUMBER, got {text!r}") from None


def pose(text: str) -> tuple[float, float, float]:
    """``X,Y,THETA``, three finite numbers (``dwmr eval --origin``)."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected X,Y,THETA, got {text!r}")
    return values


def add_settings_argument(parser: argparse.ArgumentParser) -> None:
    """``--set NAME=VALUE`` (repeatable), ``--param`` (its older spelling for the
    controller's parameters) and ``--params-file``."""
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
    parser.add_argument("--params-file", default=None, metavar="FILE",
                        help="a controller node params file (ros__parameters of its "
                             "controller or /** section, e.g. dwmr tune's gains.yaml): its "
                             "gains as controller settings, before --param and --set")


def settings_from_args(args: argparse.Namespace) -> dict:
    """The ``--params-file``, ``--param`` and ``--set`` fields by qualified name, each checked
    (one line); later ones win."""
    params = [text if text.startswith("controller.") else f"controller.{text}"
              for text in getattr(args, "param", [])]
    out = {}
    if getattr(args, "params_file", None):
        out.update(settings_from_params_file(args.params_file))
    out.update(parse_settings([*params, *getattr(args, "settings", [])]))
    return out


def read_yaml(path: str, what: str = "params file"):
    """A YAML file's document, or one :class:`ConfigError` line saying why not."""
    from dwmr_stsmc.ros.param_files import load_params_file

    try:
        return load_params_file(path)
    except ConfigError as err:
        text = str(err)
        if what != "params file" and text.startswith("params file "):
            text = what + text[len("params file"):]
        raise ConfigError(text) from None


def params_file_values(path: str) -> dict:
    """The ``ros__parameters`` that apply to the controller node (``/controller``) in a
    params file, merged in the file's order: its ``controller``, ``/controller``, ``/**``
    sections, matched as rcl matches them."""
    from dwmr_stsmc.ros.param_files import section_applies

    doc = read_yaml(path)
    sections = _sections(doc)
    values: dict = {}
    matched = False
    for section, params in sections:
        if not section_applies(section, NODE_SECTION):
            continue
        if params is not None and not isinstance(params, dict):
            raise ConfigError(f"params file {path}: ros__parameters of {section} is not a "
                              "mapping")
        values.update(params or {})
        matched = True
    if not matched:
        names = ", ".join(s for s, _ in sections) or "none"
        raise ConfigError(f"params file {path} has no section for the controller node "
                          f"(controller: or /**:); its sections: {names}")
    return values


def _sections(doc) -> list[tuple[str, object]]:
    """``(section, ros__parameters)`` of a params file, sections named as
    :func:`dwmr_stsmc.ros.param_files.params_file_sections` names them."""
    out: list = []

    def walk(node, path):
        if not isinstance(node, dict):
            return
        for key, value in node.items():
            if key == "ros__parameters":
                out.append(("/".join(path), value))
            else:
                walk(value, [*path, str(key).strip("/")] if path else [str(key)])

    walk(doc, [])
    return out


def settings_from_params_file(path: str) -> dict:
    """A controller params file as settings: each gain ``NAME`` as ``controller.NAME``,
    ``period`` and ``predict_odometry`` as the run's; the node's other parameters are
    checked and skipped. An unknown name or a bad value is one :class:`ConfigError` line."""
    from dwmr_stsmc.ros.params import CONTROLLER_NODE_PARAMETERS

    out: dict = {}
    for name, value in params_file_values(path).items():
        name = str(name)
        if name in PARAMETERS:
            qualified, spec = f"controller.{name}", PARAMETERS[name]
        elif name in NODE_RUN_FIELDS:
            qualified = NODE_RUN_FIELDS[name]
            spec = FIELDS[qualified].spec
        elif name in CONTROLLER_NODE_PARAMETERS or name == "use_sim_time":
            if name != "use_sim_time":
                _checked(path, name, CONTROLLER_NODE_PARAMETERS[name], value)
            continue
        else:
            known = sorted({*PARAMETERS, *CONTROLLER_NODE_PARAMETERS})
            close = difflib.get_close_matches(name, known, n=1)
            hint = f" (did you mean {close[0]}?)" if close else ""
            raise ConfigError(f"params file {path}: unknown controller parameter "
                              f"{name!r}{hint}")
        out[qualified] = _checked(path, name, spec, value)
    return out


def _checked(path: str, name: str, spec, value):
    try:
        return coerce(name, spec, value)
    except ConfigError as err:
        raise ConfigError(f"params file {path}: {err}") from None
