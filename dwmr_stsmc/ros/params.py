"""ROS parameters of the nodes: one table per node, descriptors generated from it.

The controller's gains, limits and options are :data:`dwmr_stsmc.core.controllers.PARAMETERS`
(never restated here); the node options below use the same :class:`Param` record. The
simulator's physical parameters take their defaults from the core's dataclasses and its
uncertainties from the chosen profile. Every parameter gets a ``ParameterDescriptor`` with
its description and, for numbers, a ``FloatingPointRange``/``IntegerRange``, so
``ros2 param describe`` shows what is allowed and rclpy refuses values outside the range
before the node's own check runs.

Parameters given to a node that it does not declare (a misspelt name in a params file or a
``-p``), and params files none of whose sections applies to the node (a misspelt node name),
are reported by :func:`.param_files.check_parameters` once per name, with the closest
declared name; with ``strict_parameters`` the node refuses to start instead. An integer
given for a double (``k1: 2``) is taken as that double; a bool or a string for a number is
refused.

Nothing of ROS is imported at module level (``rcl_interfaces`` inside :func:`descriptor`,
rclpy's ``Parameter`` inside :func:`declare`), so the pure counterparts of the nodes
(``control_loop``) import this module without ROS; :func:`coerce`, :func:`controller_config`
and the params-file helpers are tested without ``rclpy.init()``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace

import yaml

from dwmr_stsmc.core.closed_loop import CONTROL_PERIOD
from dwmr_stsmc.core.controllers import (
    CONTROLLER_KINDS,
    PARAMETERS,
    check_k2_direction,
    validate_params,
)
from dwmr_stsmc.core.errors import ConfigError
from dwmr_stsmc.core.following import HOLD_DETECT_TIME
from dwmr_stsmc.core.params import Param, coerce
from dwmr_stsmc.core.plant import POWERBOT_PARAMETERS, PROFILES, UNCERTAINTY_PARAMETERS, Uncertainty
from dwmr_stsmc.core.run_config import TRAJECTORY_PARAMETERS, RunConfig, TrajectorySpec
from dwmr_stsmc.plants import PLANTS

# --- controller node ------------------------------------------------------------------

CONTROLLER_NODE_PARAMETERS: dict[str, Param] = {
    "controller": Param("stsmc", "controller kind; a change resets its state",
                        choices=CONTROLLER_KINDS),
    "period": Param(CONTROL_PERIOD, "control period on the node clock, s (paper: 0.015)",
                    1e-3, 1.0),
    "odom_timeout": Param(0.2, "zero command when the newest odometry is older than this, s",
                          1e-3, 5.0),
    "dist_stop": Param(1.0, "zero command while the robot is farther than this from the "
                            "reference, m (0 disables)", 0.0, 1000.0),
    "use_stamped": Param(False, "publish cmd_vel as geometry_msgs/TwistStamped, not Twist"),
    "predict_odometry": Param(True, "predict the pose from the odometry stamp to the control "
                                    "instant with the odometry's own twist (1)"),
    "diagnostics_period": Param(0.0, "publish /diagnostics at most this often, s "
                                     "(0: every tick)", 0.0, 60.0),
    "frame_id": Param("odom", "frame of the reference and of reference_sample"),
    "base_frame_id": Param("base_link", "frame of the robot (cmd_vel, child of reference_sample)"),
    "realtime_priority": Param(0, "SCHED_FIFO priority of the node's process, 1-99 (0: the "
                                  "default scheduler; needs CAP_SYS_NICE or an rtprio limit)",
                               0, 99),
    "check_frames": Param(True, "refuse odometry whose frame_id / child_frame_id are not "
                                "frame_id / base_frame_id, and a reference in another frame"),
    "odom_jump_xy": Param(0.15, "latched stop when an odometry pose lies farther than this "
                                "from the previous sample's prediction, m (0: off)", 0.0, 100.0),
    "odom_jump_theta": Param(0.3, "latched stop when an odometry heading lies farther than "
                                  "this from the previous sample's prediction, rad (0: off)",
                             0.0, 10.0),
    "clock_timeout": Param(0.5, "with use_sim_time: zero command when /clock has not advanced "
                                "for this long of wall time, s", 0.01, 60.0),
    "lockstep": Param(False, "with use_sim_time, on this package's simulator in lockstep: "
                             "the time from its lockstep instants (each once its odometry "
                             "has come) and odom, both reliable, so that no instant is lost "
                             "(read-only; a robot's driver: false, odom best effort)"),
    "goal_xy_tolerance": Param(0.05, "after the reference ends: the goal (its last pose) is "
                                     "reached within this distance, m (0: no goal check, "
                                     "brake to zero at the end)", 0.0, 10.0),
    "goal_theta_tolerance": Param(0.1, "after the reference ends: the goal is reached within "
                                       "this heading error, rad", 0.0, 3.15),
    "goal_settle_time": Param(1.0, "after the reference ends outside the goal tolerance: keep "
                                   "closing on its last pose this long, s, then hold still",
                              0.0, 60.0),
    "speed_limit": Param(0.0, "largest speed of the reference followed, m/s (0: no limit): "
                              "the reference is slowed down, its progress rate ds/dt in "
                              "[0, 1], so that |v_r| stays within it; with a speed_limit "
                              "message as well, the smaller of the two holds",
                         0.0, math.inf),
    "speed_limit_accel": Param(0.5, "under a speed limit the slowed reference's |dv_r/dt| "
                                    "stays within this and accel_v_max, m/s^2 (the reference "
                                    "node's accel_limit by default)", 1e-3, 100.0),
    "hold_detect_time": Param(HOLD_DETECT_TIME, "the robot is held (HELD: the reference waits, the "
                                   "integral terms freeze) once it has not followed the "
                                   "command for this long: its measured speed below a fifth "
                                   "of a command of at least 0.05 m/s or 0.1 rad/s, s "
                                   "(0: never held)", 0.0, 10.0),
}

# --- simulator node -------------------------------------------------------------------

UNCERTAINTY_FIELDS = tuple(f.name for f in fields(Uncertainty))

SIMULATOR_NODE_PARAMETERS: dict[str, Param] = {
    "profile": Param("nominal", "uncertainty profile; its fields are the defaults of the "
                                "uncertainty parameters", choices=tuple(PROFILES)),
    "plant": Param("emulated", "the robot's body: emulated (dynamics (2)) or mujoco (the "
                               "same firmware on MuJoCo's contact physics, the extra mujoco)",
                   choices=PLANTS),
    "world": Param("", "with plant mujoco: a YAML file of the floor's World fields "
                       "(friction, ramp, bump, patch); empty: a flat floor"),
    "x0": Param(0.0, "initial x, m", -1e6, 1e6),
    "y0": Param(0.0, "initial y, m", -1e6, 1e6),
    "theta0": Param(0.0, "initial heading, rad", -10.0, 10.0),
    "use_stamped": Param(False, "cmd_vel is geometry_msgs/TwistStamped, not Twist"),
    "publish_tf": Param(True, "broadcast odom -> base_link on /tf (needs tf2_msgs)"),
    "frame_id": Param("odom", "odometry frame"),
    "base_frame_id": Param("base_link", "robot frame"),
    "publish_clock": Param(False, "own the time: publish /clock (run the other nodes with "
                                  "use_sim_time)"),
    "lockstep": Param(False, "with publish_clock: advance past a control instant only once "
                             "its command has arrived (or lockstep_timeout passed)"),
    "control_period": Param(CONTROL_PERIOD, "control instants of the lockstep, s "
                                            "(the controller's period)", 1e-3, 1.0),
    "clock_period": Param(0.005, "sim-time step of /clock when not in lockstep, s", 1e-4, 1.0),
    "real_time_factor": Param(1.0, "sim seconds per wall second with publish_clock "
                                   "(0: as fast as possible)", 0.0, 1000.0),
    "lockstep_timeout": Param(0.5, "wall time the lockstep waits for a command, s", 1e-3, 60.0),
    "clock_start": Param(1.0, "sim time at start when publishing /clock, s", 0.0, 1e9),
    "start_time": Param(0.0, "the robot is held at rest until this time, s (0: from the "
                             "first step)", 0.0, 1e10),
    "stop_time": Param(0.0, "stop advancing at this sim time, s (0: never)", 0.0, 1e10),
    "paused": Param(False, "hold the simulation (the clock and the robot)"),
    "diagnostics_period": Param(1.0, "wall time between /diagnostics, s", 0.01, 60.0),
    "realtime_priority": Param(0, "SCHED_FIFO priority of the node's process, 1-99 (0: the "
                                  "default scheduler)", 0, 99),
}
SIMULATOR_DYNAMIC = ("paused", "real_time_factor", "lockstep_timeout", "stop_time",
                     "diagnostics_period")

# --- reference node -------------------------------------------------------------------

REFERENCE_NODE_PARAMETERS: dict[str, Param] = {
    "trajectory": Param("C1", "shape (C1, C2, circle, backward_circle, figure8, line) or "
                              "csv with 'file', or a path to a .csv of t,x,y rows"),
    "file": Param("", "CSV file of t,x,y waypoints for trajectory csv"),
    # The shape's options are the core's (TRAJECTORY_PARAMETERS); the figure-eight's
    # period is shape_period here, beside the node's sample periods.
    **{("shape_period" if name == "period" else name): spec
       for name, spec in TRAJECTORY_PARAMETERS.items()},
    "x0": Param(0.0, "start x, m", -1e6, 1e6),
    "y0": Param(0.0, "start y, m", -1e6, 1e6),
    "theta0": Param(0.0, "start heading, rad", -10.0, 10.0),
    "start_time": Param(0.0, "absolute time the trajectory starts, s on the node clock "
                             "(0: stamps from zero, started by the controller on reception)",
                        0.0, 1e10),
    "start_delay": Param(0.0, "with start_time 0: start this long after publication, s",
                         0.0, 3600.0),
    "duration": Param(0.0, "end the trajectory after this long, s (0: as the shape, endless "
                           "shapes up to horizon); see ramp_out", 0.0, 1e6),
    "horizon": Param(300.0, "how far an endless trajectory is published, s; see ramp_out",
                     1.0, 1e6),
    "ramp_out": Param(True, "a trajectory that duration or horizon cuts while moving comes to "
                            "rest after the cut within accel_limit (a half cosine, the ramp-in "
                            "reversed; C1: 1.57 s) instead of ending at speed"),
    "sample_period": Param(0.02, "time between published poses, s", 1e-3, 10.0),
    "ramp_sample_period": Param(0.001, "time between published poses during the ramp-in, s",
                                1e-4, 10.0),
    "frame_id": Param("odom", "frame of the path"),
    "follow_plans": Param(True, "subscribe plan and odom and serve follow_path (false: only "
                                "the parameter trajectory, no odometry read, parameters "
                                "served within 50 ms; start-up only)"),
}

# --- recorder node --------------------------------------------------------------------

RECORDER_DEFAULT_TOPICS = ("cmd_vel", "odom", "ground_truth", "reference", "reference_sample",
                           "controller_state", "/diagnostics", "/tf", "/clock")

# ``topics`` is a string array: its default is a tuple (``Param`` records are immutable),
# declared as a list.
RECORDER_NODE_PARAMETERS: dict[str, Param] = {
    "output": Param("", "bag directory to create; it must not exist (empty: "
                        "rosbag2_<date>-<time> in the working directory)"),
    "topics": Param(RECORDER_DEFAULT_TOPICS, "topics to record, relative names resolved and "
                                             "remapped as usual; [\"*\"] records every topic"),
    "flush_period": Param(0.5, "the open chunk is written (and fsynced) at least this often, "
                               "s in (0, 1]: what a SIGKILL can lose", 1e-3, 1.0),
    "max_duration_s": Param(0.0, "start a new <name>_<i>.mcap file after this long, s "
                                 "(0: never)", 0.0, 1e7),
    "max_size_mb": Param(0.0, "start a new <name>_<i>.mcap file after this size, MB (0: never)",
                         0.0, 1e7),
    "discovery_period": Param(0.5, "how often the graph is polled for the topics, s",
                              1e-3, 60.0),
    "compression": Param("none", "compression of each MCAP chunk",
                         choices=("none", "zstd", "lz4")),
    "fsync": Param(True, "fsync the file at every flush (by a thread of the writer), so a "
                         "power loss loses no more than a SIGKILL"),
    "queue_depth": Param(20000, "history depth of each subscription (deeper than its "
                                "publishers', so that what they resend after a stall fits)",
                         1, 1_000_000),
    "diagnostics_period": Param(1.0, "time between /diagnostics reports, s", 1e-2, 3600.0),
}

# --- options of every node ------------------------------------------------------------

STRICT_PARAMETERS = Param(False, "refuse to start on a parameter this node does not declare, "
                                 "or on a params file none of whose sections applies to it "
                                 "(false: warn and start)")

# --- descriptors ----------------------------------------------------------------------


def descriptor(name: str, spec: Param, *, read_only: bool = False):
    """The ``ParameterDescriptor`` of one parameter: description and range or choices."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    desc = ParameterDescriptor(name=name, description=spec.description, read_only=read_only)
    default = spec.default
    if spec.choices:
        desc.additional_constraints = "one of: " + ", ".join(spec.choices)
    elif isinstance(default, bool) or isinstance(default, str):
        pass
    elif isinstance(default, int):
        desc.integer_range = [IntegerRange(from_value=int(spec.low), to_value=int(spec.high),
                                           step=1)]
    elif spec.low is not None and spec.high is not None:
        desc.floating_point_range = [FloatingPointRange(from_value=float(spec.low),
                                                        to_value=float(spec.high), step=0.0)]
    return desc


def declare(node, table: dict[str, Param], *, read_only=(), defaults: dict | None = None) -> dict:
    """Declare every parameter of ``table`` on ``node``; return their current values.

    ``defaults`` overrides a spec's default (e.g. a profile's value); names in
    ``read_only`` can be set only at start-up. An integer given for a double (``k1: 2`` in a
    params file, ``-p k1:=2``, and at run time ``ros2 param set /controller k1 2``) is taken
    as that double; any other type than the parameter's is a :class:`ConfigError` naming it
    at start, and refused by rclpy at run time.
    """
    from rclpy.exceptions import InvalidParameterTypeException

    _accept_integers_for_doubles_at_run_time(node)
    values = {}
    for name, spec in table.items():
        default = spec.default if defaults is None else defaults.get(name, spec.default)
        if isinstance(spec.default, float) and not isinstance(default, bool):
            default = float(default)
        if isinstance(default, tuple):
            default = list(default)
        _accept_integer_for_double(node, name, spec)
        try:
            param = node.declare_parameter(name, default,
                                           descriptor(name, spec, read_only=name in read_only))
        except InvalidParameterTypeException as err:
            given = node._parameter_overrides[name].value
            raise ConfigError(f"parameter {name} must be {_type_name(spec.default)}, got "
                              f"{_yaml_text(given)} ({_type_name(given)})") from err
        values[name] = param.value
    return values


def _accept_integer_for_double(node, name: str, spec: Param) -> None:
    """Replace an integer override of a double parameter by the double (rclpy refuses it).

    rclpy keeps the overrides for a node (params files, ``-p``) in ``_parameter_overrides``
    and takes its value from there in ``declare_parameter``.
    """
    from rclpy.parameter import Parameter

    overrides = getattr(node, "_parameter_overrides", {})
    given = overrides.get(name)
    if (given is not None and isinstance(spec.default, float)
            and type(given.value) is int):   # noqa: E721 - bool is an int, and stays refused
        overrides[name] = Parameter(name, value=float(given.value))


def _accept_integers_for_doubles_at_run_time(node) -> None:
    """Make an integer set for a declared double parameter (SetParameters with an INTEGER
    value: ``ros2 param set /controller k1 2``) that double, before rclpy checks its type
    against the descriptor; once per node (rclpy joins the lists its pre-set callbacks
    return, so a second one would set each parameter twice)."""
    from rclpy.parameter import Parameter

    if getattr(node, "_dwmr_integers_for_doubles", False):
        return
    node._dwmr_integers_for_doubles = True

    def as_doubles(params):
        return [Parameter(p.name, Parameter.Type.DOUBLE, float(p.value))
                if p.type_ is Parameter.Type.INTEGER and node.has_parameter(p.name)
                and node.describe_parameter(p.name).type == Parameter.Type.DOUBLE.value
                else p for p in params]

    node.add_pre_set_parameters_callback(as_doubles)


def _type_name(value) -> str:
    if isinstance(value, bool):
        return "a bool"
    if isinstance(value, int):
        return "an integer"
    if isinstance(value, float):
        return "a double"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, (list, tuple)):
        return "a list"
    return f"a {type(value).__name__}"


def _yaml_text(value) -> str:
    """A value as a params file writes it (``true``, ``2``, ``[a, b]``), on one line."""
    text = yaml.safe_dump(value, default_flow_style=True, width=10_000).strip()
    return text[:-4].strip() if text.endswith("\n...") else text.removesuffix("...").strip()


# --- the controller's configuration ---------------------------------------------------


@dataclass(frozen=True)
class ControllerConfig:
    """Everything the controller node is configured with, validated as one."""

    controller: str
    period: float
    odom_timeout: float
    dist_stop: float
    use_stamped: bool
    predict_odometry: bool
    diagnostics_period: float
    frame_id: str
    base_frame_id: str
    realtime_priority: int
    check_frames: bool
    odom_jump_xy: float
    odom_jump_theta: float
    clock_timeout: float
    lockstep: bool
    goal_xy_tolerance: float
    goal_theta_tolerance: float
    goal_settle_time: float
    speed_limit: float
    speed_limit_accel: float
    hold_detect_time: float
    gains: tuple[tuple[str, object], ...]

    @property
    def gain_dict(self) -> dict:
        return dict(self.gains)

    def with_values(self, changes: dict, *, direction: int | None = None) -> "ControllerConfig":
        """A new configuration with ``changes`` applied, or :class:`ConfigError` saying why.

        ``direction`` is the current reference's (+1 forward, -1 backward): without the
        sign rule, ``k2`` must carry its sign (Theorem 2).
        """
        unknown = set(changes) - set(CONTROLLER_NODE_PARAMETERS) - set(PARAMETERS)
        if unknown:
            raise ConfigError(f"unknown parameter(s): {', '.join(sorted(unknown))}")
        node = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "gains"}
        gains = self.gain_dict
        for name, value in changes.items():
            if name in CONTROLLER_NODE_PARAMETERS:
                node[name] = coerce(name, CONTROLLER_NODE_PARAMETERS[name], value)
            else:
                gains[name] = value
        if not node["period"] > 0.0:
            raise ConfigError(f"period must be > 0, got {node['period']!r}")
        gains = validate_params(gains)
        if direction is not None:
            check_k2_direction(gains["k2"], direction, gains["k2_sign_rule"])
        return replace(self, **node, gains=tuple(gains.items()))


def controller_config(values: dict, *, direction: int | None = None) -> ControllerConfig:
    """Build a :class:`ControllerConfig` from parameter values (defaults for the missing)."""
    defaults = {name: spec.default for name, spec in CONTROLLER_NODE_PARAMETERS.items()}
    base = ControllerConfig(**defaults, gains=tuple(validate_params({}).items()))
    return base.with_values(values, direction=direction)


def uncertainty_defaults(profile_name: str) -> dict:
    """The fields of a profile, as the defaults of the simulator's uncertainty parameters."""
    if profile_name not in PROFILES:
        raise ConfigError(f"unknown profile {profile_name!r}; known: {', '.join(PROFILES)}")
    base = PROFILES[profile_name]
    return {name: getattr(base, name) for name in UNCERTAINTY_FIELDS}


def simulator_tables(profile_name: str) -> tuple[dict[str, Param], dict[str, Param]]:
    """Parameter tables of the Powerbot's physical parameters and of the uncertainties:
    :data:`dwmr_stsmc.core.plant.POWERBOT_PARAMETERS` and ``UNCERTAINTY_PARAMETERS``, the
    uncertainties' defaults taken from the profile."""
    defaults = uncertainty_defaults(profile_name)
    uncertain = {name: replace(spec, default=type(spec.default)(defaults[name]))
                 for name, spec in UNCERTAINTY_PARAMETERS.items()}
    return dict(POWERBOT_PARAMETERS), uncertain


# --- an experiment's fields as the nodes' parameters -------------------------------------


def trajectory_spec(values: dict) -> TrajectorySpec:
    """The core trajectory the reference node's parameters name."""
    return TrajectorySpec(values["trajectory"], values["v"], values["w"], values["size"],
                          values["shape_period"], values["ramp_in"], values["accel_limit"],
                          values["file"])


def experiment_parameters(exp: RunConfig) -> dict[str, dict]:
    """Every field of ``exp`` as the parameters of the node that uses it: the trajectory's
    options for ``reference``, the physical parameters and uncertainties for ``simulator``,
    the gains, period and prediction for ``controller`` (their placement, clock and safety
    options are the caller's)."""
    t = exp.trajectory
    return {
        "reference": {"trajectory": t.name, "v": t.v, "w": t.w, "size": t.size,
                      "shape_period": t.period, "ramp_in": t.ramp_in,
                      "accel_limit": t.accel_limit, "file": t.file},
        "simulator": {"profile": exp.profile, **asdict(exp.plant), **asdict(exp.uncertainty),
                      "control_period": exp.control_period},
        "controller": {"controller": exp.controller, "period": exp.control_period,
                       "predict_odometry": exp.predict, **asdict(exp.gains)},
    }
