"""``dwmr replay BAG [--controller KIND] [--node]``: a recording's odometry and reference
through a controller, offline (:func:`dwmr_stsmc.analysis.replay.replay_bag`) or through
the controller node in lockstep (:func:`~dwmr_stsmc.analysis.replay.replay_through_node`),
its commands compared with the recorded ones."""

from __future__ import annotations

import math
import sys

from dwmr_stsmc.analysis.replay import replay_bag, replay_through_node
from dwmr_stsmc.analysis.strict_json import dumps
from dwmr_stsmc.bag import open_bag
from dwmr_stsmc.cli.options import name_value
from dwmr_stsmc.core.controllers import CONTROLLER_KINDS
from dwmr_stsmc.core.errors import DwmrError


def add_arguments(parser) -> None:
    parser.add_argument("bag", help="recorded run (any bag `dwmr eval` reads)")
    parser.add_argument("--controller", choices=CONTROLLER_KINDS, default=None,
                        help="controller to replay (default: the recorded run's, from the "
                             "figures.json `dwmr experiment` writes beside its bag)")
    parser.add_argument("--param", type=name_value, action="append", default=[],
                        metavar="NAME=VALUE",
                        help="controller parameter, e.g. a_v=0.8 (repeatable)")
    parser.add_argument("--odom-topic", default="odom")
    parser.add_argument("--reference-topic", default="reference_sample")
    parser.add_argument("--cmd-topic", default="cmd_vel")
    parser.add_argument("--state-topic", default="controller_state",
                        help="the controller's internals (stamp, v_cmd, w_cmd, odom_age columns)")
    parser.add_argument("--cmd-source", choices=("auto", "controller_state", "cmd_vel"),
                        default="auto", help="recorded commands from controller_state (exact "
                                             "tick times; auto: when present) or cmd_vel")
    parser.add_argument("--trajectory", help="reference from the core instead of the bag")
    parser.add_argument("--start", type=float, default=None,
                        help="bag time (s) at which --trajectory starts (default: first tick)")
    parser.add_argument("--no-predict", dest="predict", action="store_false",
                        help="use the odometry pose as is (no prediction to the tick)")
    parser.add_argument("--tolerance", type=float, default=None,
                        help="exit 2 if a command differs by more than this (m/s or rad/s)")
    parser.add_argument("--json", action="store_true", help="print the comparison as JSON")
    node = parser.add_argument_group("through the controller node (--node)")
    node.add_argument("--node", action="store_true",
                      help="replay through a real controller node (its own process and "
                           "ROS_DOMAIN_ID, use_sim_time) in lockstep on the bag's clock, and "
                           "compare it with the recorded commands and the offline replay")
    node.add_argument("--path-topic", default="reference",
                      help="the timed reference the node follows (nav_msgs/Path)")
    node.add_argument("--answer-timeout", type=float, default=None, metavar="S",
                      help="wall seconds the node has to answer a tick (default 10)")
    node.add_argument("--logs", metavar="DIR", help="keep the node's log in DIR")


def _controller_and_params(args) -> tuple[str, dict, bool]:
    """The controller, its parameters and prediction: ``--controller`` and ``--param``, on
    top of the recorded run's (what ``dwmr experiment`` wrote beside its bag) if any."""
    from dwmr_stsmc.analysis.replay.node import recorded_run

    recorded = recorded_run(args.bag)
    kind = args.controller or recorded.get("controller")
    if not kind:
        # A path that is no bag is said so first: no controller would replay it.
        with open_bag(args.bag):
            pass
        raise DwmrError(f"{args.bag}: give --controller (no figures.json of `dwmr experiment` "
                        "beside the bag says which controller recorded it)")
    params = {}
    if kind == recorded.get("controller"):
        params = {k.split(".", 1)[1]: v for k, v in (recorded.get("settings") or {}).items()
                  if k.startswith("controller.")}
    for key, value in args.param:
        params[key] = value
    predict = args.predict and bool(recorded.get("predict", True))
    return kind, params, predict


def _print_node(res: dict) -> None:
    print(f"{res['bag']}: controller node ({res['controller']}) in lockstep over "
          f"{res['ticks']} ticks ({res['not_run']} not run, {res['skipped']} skipped), "
          f"{res['ticks_per_s']:.0f} ticks/s, reference {res['reference']}")
    for ch, unit in (("v", "m/s"), ("w", "rad/s")):
        print(f"  {ch}: max |node - recorded| {res[f'max_abs_diff_{ch}']:.3g} {unit} at "
              f"t = {res[f'max_abs_diff_{ch}_t']:.3f} s, RMS {res[f'rms_diff_{ch}']:.3g} {unit}")
    print(f"  max |node - offline replay| {res['vs_offline_max_abs_diff']:.3g}; "
          f"offline vs recorded {res['offline_max_abs_diff']:.3g}")


def run(args) -> int:
    if args.tolerance is not None and not args.tolerance >= 0:
        raise DwmrError(f"--tolerance must be >= 0, got {args.tolerance}")
    kind, params, predict = _controller_and_params(args)
    if args.node:
        from dwmr_stsmc.analysis.replay.node import ANSWER_TIMEOUT_S

        timeout = ANSWER_TIMEOUT_S if args.answer_timeout is None else args.answer_timeout
        if not (math.isfinite(timeout) and timeout > 0):
            raise DwmrError(f"--answer-timeout must be > 0 s, got {timeout:g}")
        if args.trajectory:
            raise DwmrError("--node follows the bag's timed reference (nav_msgs/Path): "
                            "--trajectory is for the offline replay")
        res = replay_through_node(args.bag, controller=kind, params=params,
                                  odom_topic=args.odom_topic, path_topic=args.path_topic,
                                  reference_topic=args.reference_topic, cmd_topic=args.cmd_topic,
                                  state_topic=args.state_topic, cmd_source=args.cmd_source,
                                  predict=predict, answer_timeout=timeout, log_dir=args.logs)
        _report(res, args.json, _print_node)
        worst = max(res["max_abs_diff_v"], res["max_abs_diff_w"])
    else:
        from dwmr_stsmc.analysis.replay.node import split_params

        gains, node_only = split_params(params)
        if node_only:
            raise DwmrError(f"{', '.join(node_only)}: a parameter of the controller node, "
                            "not of the controller: give --node")
        res = _offline(args, kind, gains, predict)
        worst = max(res["v_max_diff"], res["w_max_diff"])
    if args.tolerance is not None and worst > args.tolerance:
        return 2
    return 0


def _offline(args, kind: str, params: dict, predict: bool) -> dict:
    res = replay_bag(args.bag, controller=kind, params=params,
                     odom_topic=args.odom_topic, reference_topic=args.reference_topic,
                     cmd_topic=args.cmd_topic, state_topic=args.state_topic,
                     cmd_source=args.cmd_source, trajectory=args.trajectory, start=args.start,
                     predict=predict)
    res.pop("_series")
    res.pop("_ticks_ns")
    _report(res, args.json, _print_offline)
    return res


def _print_offline(res: dict) -> None:
    print(f"{res['bag']}: {res['controller']} replayed over {res['ticks']} ticks "
          f"({res['skipped']} skipped), reference {res['reference']}")
    for ch, unit in (("v", "m/s"), ("w", "rad/s")):
        print(f"  {ch}: max |diff| {res[f'{ch}_max_diff']:.3g} {unit} at "
              f"t = {res[f'{ch}_max_diff_t']:.3f} s, RMS {res[f'{ch}_rms_diff']:.3g} {unit}")


def _report(res: dict, as_json: bool, print_text) -> None:
    """The warnings on stderr, then the result as JSON (non-finite as null) or as text."""
    for w in res["warnings"]:
        print(f"dwmr replay: warning: {w}", file=sys.stderr)
    if as_json:
        print(dumps(res, indent=2))
    else:
        print_text(res)
