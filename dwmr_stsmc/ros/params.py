"""ROS parameters of the nodes: one table per node, descriptors generated from it.

The controller's gains, limits and options are :data:`dwmr_stsmc.core.controllers.PARAMETERS`
(never restated here); the node options below use the same :class:`Param` record. The
simulator's physical parameters take their defaults from the core's dataclasses and its
uncertainties from the chosen profile. Every parameter gets a ``ParameterDescriptor`` with
its description and, for numbers, a ``FloatingPointRange``/``IntegerRange``, so
``ros2 param describe`` shows what is allowed and rclpy refuses values outside the range
before the node's own check runs.

Only ``rcl_interfaces`` messages are imported; :func:`coerce` and :func:`controller_config`
are pure and tested without ``rclpy.init()``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

from dwmr_stsmc.core.closed_loop import CONTROL_PERIOD
from dwmr_stsmc.core.controllers import (CONTROLLER_KINDS, PARAMETERS, Param, check_k2_direction,
                                         validate_params)
from dwmr_stsmc.core.errors import ConfigError
from dwmr_stsmc.core.plant import PROFILES, UNCERTAINTY_RANGES, PowerbotParams, Uncertainty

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
}

# --- simulator node -------------------------------------------------------------------

_POWERBOT_DOC = {
    "mass": ("robot mass without payload, kg", 1.0, 1000.0),
    "inertia": ("moment of inertia about z at the centre of mass, kg m^2", 0.01, 1000.0),
    "wheel_radius": ("wheel radius, m (not published; this package's choice)", 0.01, 1.0),
    "track": ("distance between the wheels, m", 0.05, 5.0),
    "com_offset": ("centre of mass ahead of the axle, m", -1.0, 1.0),
    "torque_max": ("motor torque limit per wheel, N m", 0.01, 1000.0),
    "v_max": ("linear velocity limit, m/s", 1e-3, 10.0),
    "w_max": ("angular velocity limit, rad/s", 1e-3, 20.0),
    "loop_period": ("internal velocity loop period, s", 1e-4, 0.1),
    "kp_v": ("velocity loop PD (7): proportional gain, linear", 0.0, 1e4),
    "kd_v": ("velocity loop PD (7): derivative gain, linear", 0.0, 1e4),
    "kp_w": ("velocity loop PD (7): proportional gain, angular", 0.0, 1e4),
    "kd_w": ("velocity loop PD (7): derivative gain, angular", 0.0, 1e4),
    "n_v": ("velocity loop PD (7): derivative filter N, linear, rad/s", 1e-3, 1e4),
    "n_w": ("velocity loop PD (7): derivative filter N, angular, rad/s", 1e-3, 1e4),
    "command_timeout": ("firmware watchdog: no command for this long -> rest, s", 1e-3, 60.0),
}
_UNCERTAINTY_DOC = {
    "payload": ("payload on top of the nominal mass, kg (Powerbot: up to 100)", 0.0, 100.0),
    "disturbance_force": ("disturbance force opposing motion, N", -1e4, 1e4),
    "disturbance_moment": ("disturbance moment about z, N m", -1e4, 1e4),
    "disturbance_freq": ("disturbance frequency, Hz (0: constant)", 0.0, 100.0),
    "actuator_lag": ("first-order lag from commanded to actual torque, s", 0.0, 10.0),
    "command_latency": ("latency from a command's issue to the velocity loop, s", 0.0, 10.0),
    "odom_period": ("period of the odometry (SIP packets: 0.1 on a Powerbot), s", 1e-3, 10.0),
    "odom_noise_xy": ("odometry position noise, standard deviation, m", 0.0, 10.0),
    "odom_noise_theta": ("odometry heading noise, standard deviation, rad", 0.0, 10.0),
    "odom_quant_xy": ("odometry position quantum, m (SIP: 0.001)", 0.0, 1.0),
    "odom_quant_theta": ("odometry heading quantum, rad (SIP: 2 pi / 4096)", 0.0, 1.0),
    "seed": ("seed of the odometry noise", 0, 2 ** 31 - 1),
    # Issue 9; ranges from the core's UNCERTAINTY_RANGES, so the node and the core agree.
    "friction_coulomb": ("Coulomb friction of both wheels together, N (half at each wheel, "
                         "against its surface speed)", *UNCERTAINTY_RANGES["friction_coulomb"]),
    "friction_viscous": ("viscous friction of both wheels together, N s/m on each wheel's "
                         "surface speed", *UNCERTAINTY_RANGES["friction_viscous"]),
    "wheel_slip": ("longitudinal slip ratio: the body moves (1 - slip) of the wheels' speed; "
                   "the encoders count the wheel", *UNCERTAINTY_RANGES["wheel_slip"]),
    "odom_radius_error": ("relative error of the wheel radius the odometry assumes (0.01: "
                          "1 % too large; its pose drifts)",
                          *UNCERTAINTY_RANGES["odom_radius_error"]),
    "odom_track_error": ("relative error of the track the odometry assumes (0.01: 1 % too "
                         "wide; its heading drifts)", *UNCERTAINTY_RANGES["odom_track_error"]),
    "start_offset_x": ("offset of the start pose along x of the odom frame, m (added to x0)",
                       *UNCERTAINTY_RANGES["start_offset_x"]),
    "start_offset_y": ("offset of the start pose along y of the odom frame, m (added to y0)",
                       *UNCERTAINTY_RANGES["start_offset_y"]),
    "start_offset_theta": ("offset of the start heading, rad (added to theta0)",
                           *UNCERTAINTY_RANGES["start_offset_theta"]),
    "torque_reduction": ("fraction of torque_max lost (battery sag; 1: motors off)",
                         *UNCERTAINTY_RANGES["torque_reduction"]),
}
POWERBOT_FIELDS = tuple(f.name for f in fields(PowerbotParams))
UNCERTAINTY_FIELDS = tuple(f.name for f in fields(Uncertainty))

SIMULATOR_NODE_PARAMETERS: dict[str, Param] = {
    "profile": Param("nominal", "uncertainty profile; its fields are the defaults of the "
                                "uncertainty parameters", choices=tuple(PROFILES)),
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
    "v": Param(0.0, "speed of circle/line, m/s (0: the shape's default; < 0 for a line "
                    "driven backward)", -10.0, 10.0),
    "w": Param(0.0, "turn rate of a circle, rad/s (0: the shape's default)", -20.0, 20.0),
    "size": Param(2.0, "figure8 amplitude, m", 1e-3, 1e3),
    "shape_period": Param(30.0, "figure8 period, s", 0.1, 1e5),
    "x0": Param(0.0, "start x, m", -1e6, 1e6),
    "y0": Param(0.0, "start y, m", -1e6, 1e6),
    "theta0": Param(0.0, "start heading, rad", -10.0, 10.0),
    "ramp_in": Param(True, "start at rest, limiting the acceleration to accel_limit"),
    "accel_limit": Param(0.5, "ramp-in acceleration limit, m/s^2", 1e-3, 100.0),
    "start_time": Param(0.0, "absolute time the trajectory starts, s on the node clock "
                             "(0: stamps from zero, started by the controller on reception)",
                        0.0, 1e10),
    "start_delay": Param(0.0, "with start_time 0: start this long after publication, s",
                         0.0, 3600.0),
    "duration": Param(0.0, "end the trajectory after this long, s (0: as the shape, endless "
                           "shapes up to horizon)", 0.0, 1e6),
    "horizon": Param(300.0, "how far an endless trajectory is published, s", 1.0, 1e6),
    "sample_period": Param(0.02, "time between published poses, s", 1e-3, 10.0),
    "ramp_sample_period": Param(0.001, "time between published poses during the ramp-in, s",
                                1e-4, 10.0),
    "frame_id": Param("odom", "frame of the path"),
}

# --- descriptors ----------------------------------------------------------------------


def descriptor(name: str, spec: Param, *, read_only: bool = False) -> ParameterDescriptor:
    """The ``ParameterDescriptor`` of one parameter: description and range or choices."""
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
    ``read_only`` can be set only at start-up.
    """
    values = {}
    for name, spec in table.items():
        default = spec.default if defaults is None else defaults.get(name, spec.default)
        if isinstance(spec.default, float) and not isinstance(default, bool):
            default = float(default)
        param = node.declare_parameter(name, default,
                                       descriptor(name, spec, read_only=name in read_only))
        values[name] = param.value
    return values


def coerce(name: str, spec: Param, value):
    """``value`` checked against ``spec`` (type, range, choices) or :class:`ConfigError`."""
    if spec.choices:
        if value not in spec.choices:
            raise ConfigError(f"{name} must be one of {', '.join(spec.choices)}, got {value!r}")
        return value
    if isinstance(spec.default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{name} must be true or false, got {value!r}")
        return value
    if isinstance(spec.default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{name} must be a string, got {value!r}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{name} must be a number, got {value!r}")
    if isinstance(spec.default, int):
        if int(value) != value:
            raise ConfigError(f"{name} must be an integer, got {value!r}")
        value = int(value)
    else:
        value = float(value)
    if not math.isfinite(value) or (spec.low is not None and not spec.low <= value <= spec.high):
        raise ConfigError(f"{name} = {value!r} is outside [{spec.low}, {spec.high}]")
    return value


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
    """Parameter tables of the Powerbot's physical parameters and of the uncertainties.

    Defaults come from :class:`PowerbotParams` and from the profile, not from this module.
    """
    physical = {}
    for f in fields(PowerbotParams):
        doc, low, high = _POWERBOT_DOC[f.name]
        physical[f.name] = Param(float(f.default), doc, low, high)
    unc_defaults = uncertainty_defaults(profile_name)
    uncertain = {}
    for name in UNCERTAINTY_FIELDS:
        doc, low, high = _UNCERTAINTY_DOC[name]
        default = unc_defaults[name]
        uncertain[name] = Param(int(default) if name == "seed" else float(default), doc, low, high)
    return physical, uncertain
