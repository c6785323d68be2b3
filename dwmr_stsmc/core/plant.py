"""The emulated Powerbot: dynamics (2), its 5 ms velocity loop (5)-(7), limits, uncertainties (3).

State is ``xi = (x, y, theta)`` and ``eta = (v, w)``. The true robot obeys

    M0 eta' = -C0 eta + B0 tau - psi                                  (2)

with, for a differential robot whose centre of mass lies ``d`` ahead of the wheel axle
(Fukao et al. 2000, as used by Elyoussef et al. 2012, the paper's reference for M, C, B):

    M = [[m, 0], [0, I + m d^2]],   C eta = [-m d w^2, m d w v],   B = (1/r) [[1, 1], [L, -L]]

where ``L`` is half the track and ``tau = (tau_r, tau_l)`` the wheel torques. Every 5 ms
the firmware's velocity loop computes ``u`` with the PD with filtered derivative (7) on
``eta_c - eta`` and the inverse dynamics (5) ``tau = B^-1 (C eta + M u)`` with the
*nominal* model (no payload); the difference to the true model, the disturbance, the
actuator lag and the sensing effects are the uncertainties ``psi`` of (3).

Effects a real robot has and (2) lacks (each off by default, see
:class:`Uncertainty`): wheel friction, Coulomb and viscous, acting at the wheels' contact
as a part of ``psi``; a torque limit reduced by battery sag; a constant longitudinal slip
ratio ``s``, so the body moves ``(1 - s)`` of the wheels' surface speed; odometry that
dead-reckons its own pose from the encoders with a mis-calibrated wheel radius and track
(a systematic drift from the true pose, on which every error is measured); and an offset
of the start pose.
"""

from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass, field, fields, replace
from typing import NamedTuple

from dwmr_stsmc.core.errors import ConfigError
from dwmr_stsmc.core.geometry import Pose, saturate, sign, unicycle_step, wrap_angle
from dwmr_stsmc.core.paper import PAPER_LAB


@dataclass(frozen=True)
class PowerbotParams:
    """Physical and firmware parameters, each with its source beside it."""

    mass: float = 120.0          # kg, paper Section 4.1 and the public URDF
    inertia: float = 3.68        # kg m^2 about z at the centre of mass, public URDF
    # Wheel radius is not published. 0.1325 m (a 265 mm wheel) is this package's choice;
    # it only scales the torque limit into a force limit (2 x 20.45 / 0.1325 = 309 N).
    wheel_radius: float = 0.1325
    track: float = 0.536         # m, effective track from ARIA powerbot.p DiffConvFactor
    com_offset: float = 0.0      # m, centre of mass ahead of the axle; unknown, 0 by default
    torque_max: float = 20.45    # N m per wheel, paper Section 4.1
    v_max: float = 2.1           # m/s, paper Section 4.1
    w_max: float = 5.24          # rad/s, paper Section 4.1
    loop_period: float = 0.005   # s, the internal velocity loop, paper Section 4.1
    kp_v: float = 40.0           # PD of (7), "as indicated by the factory", Section 4.2
    kd_v: float = 20.0
    kp_w: float = 40.0
    kd_w: float = 20.0
    # Derivative filter N of (7); the paper leaves it open. With the plant eta' = u of (6)
    # the loop gain above N is about kp + kd N, so the 5 ms loop is stable only while
    # (kp + kd N) T stays well below 1: N = 5 rad/s gives 0.7 (N = 100 diverges).
    n_v: float = 5.0
    n_w: float = 5.0
    command_timeout: float = 0.5  # s without a command -> commanded to rest (the firmware's
    #                               watchdog; ros2aria uses 1 s, RosAria 0.6 s)

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not math.isfinite(value) or (value <= 0.0 and f.name != "com_offset"):
                raise ConfigError(f"Powerbot parameter {f.name} must be finite and > 0, "
                                  f"got {value!r}")


# Footprint of the payload box, m (length x width), which both the emulated and the MuJoCo
# plant load onto the deck (the public URDF's base is 0.90 x 0.68 m).
PAYLOAD_FOOTPRINT = (0.90, 0.66)

# Inclusive ranges of the Uncertainty fields that model effects (2) lacks (the others have
# their own checks below); the simulator node's parameter table reads them.
UNCERTAINTY_RANGES: dict[str, tuple[float, float]] = {
    "friction_coulomb": (0.0, 300.0),
    "friction_viscous": (0.0, 200.0),
    "wheel_slip": (0.0, 0.5),
    "odom_radius_error": (-0.1, 0.1),
    "odom_track_error": (-0.1, 0.1),
    "start_offset_x": (-10.0, 10.0),
    "start_offset_y": (-10.0, 10.0),
    "start_offset_theta": (-math.pi, math.pi),
    "torque_reduction": (0.0, 1.0),
}


@dataclass(frozen=True)
class Uncertainty:
    """The uncertainties of (3) and of sensing, as the simulator injects them."""

    payload: float = 0.0            # kg on top of the nominal mass (Powerbot: up to 100)
    disturbance_force: float = 0.0  # N opposing motion along x of the robot
    disturbance_moment: float = 0.0  # N m about z
    disturbance_freq: float = 0.0   # Hz; 0 = constant, else the disturbance is sinusoidal
    actuator_lag: float = 0.0       # s, first-order lag from commanded to actual torque
    command_latency: float = 0.0    # s from a command's issue to the velocity loop
    odom_period: float = 0.005      # s between odometry samples (Powerbot SIP default 0.1)
    odom_noise_xy: float = 0.0      # m, standard deviation of odometry position noise
    odom_noise_theta: float = 0.0   # rad, standard deviation of odometry heading noise
    odom_quant_xy: float = 0.001    # m; SIP packets carry millimetres
    odom_quant_theta: float = 2.0 * math.pi / 4096  # rad; SIP heading unit
    seed: int = 0
    # --- What a real robot has and the model lacks. Every one 0 by default (the
    # plant is then bitwise the one above); ranges in UNCERTAINTY_RANGES.
    # Coulomb friction of both wheels together, N, opposing each wheel's surface speed
    # (half at each wheel, sign(0) = 0, no stiction). Rolling resistance of a Powerbot with
    # payload on a hard floor is 0.01-0.02 x 220 kg x g = 20-45 N (rolling-resistance
    # coefficients of hard rubber tyres); range [0, 300]: 2 x 20.45 N m / 0.1325 m = 309 N
    # is all the motors can push.
    friction_coulomb: float = 0.0
    # Viscous friction of both wheels together, N s/m on each wheel's surface speed (drive
    # train, bearings); range [0, 200] (200 N s/m halves the top speed's torque margin).
    friction_viscous: float = 0.0
    # Longitudinal slip ratio s of both wheels: the body moves (1 - s) of the wheels'
    # surface speed, v and w alike; the encoders (velocity loop, odometry) count the wheel.
    # Range [0, 0.5]; a few per cent on indoor floors. Kinematic: the dynamics (2) keep
    # the wheels' velocity (a constant ratio, not a traction-force curve).
    wheel_slip: float = 0.0
    # Relative errors of the wheel radius and of the track the odometry assumes (+0.01: 1 %
    # too large). The odometry then integrates its own pose from the encoders, with
    # v_odom = (1 + e_r) v and w_odom = (1 + e_r) / (1 + e_t) w: a systematic drift. Range
    # [-0.1, 0.1]; tyre wear and load change a radius by about 1 %.
    odom_radius_error: float = 0.0
    odom_track_error: float = 0.0
    # Offset of the start pose, added in the odom frame (m, m, rad): the robot truly
    # starts there and its odometry measures it. Ranges [-10, 10] m and [-pi, pi] rad.
    start_offset_x: float = 0.0
    start_offset_y: float = 0.0
    start_offset_theta: float = 0.0
    # Fraction of torque_max lost (battery sag, a warm motor's current limit); range
    # [0, 1], 1 being motors off (coasting).
    torque_reduction: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "seed":
                continue
            if f.name in UNCERTAINTY_RANGES:
                low, high = UNCERTAINTY_RANGES[f.name]
                if not (math.isfinite(value) and low <= value <= high):
                    raise ConfigError(f"uncertainty {f.name} must be in [{low:g}, {high:g}], "
                                      f"got {value!r}")
                continue
            if not math.isfinite(value) or value < 0.0:
                if f.name in ("disturbance_force", "disturbance_moment") and math.isfinite(value):
                    continue
                raise ConfigError(f"uncertainty {f.name} must be finite and >= 0, got {value!r}")
        if self.payload > 100.0:
            raise ConfigError(f"payload {self.payload} kg exceeds the Powerbot's 100 kg")
        if self.odom_period <= 0.0:
            raise ConfigError("odom_period must be > 0")


# Named profiles. "nominal" is as close to the paper's experiment as known: no payload,
# odometry read every velocity loop (the paper reports no SIP setting; its 15 ms
# controller is only meaningful with fresh poses), SIP quantisation, no injected
# disturbance. "harsh" stacks everything the paper's psi (3) stands for.
PROFILES: dict[str, Uncertainty] = {
    "nominal": Uncertainty(),
    "sip100": Uncertainty(odom_period=0.1),
    "harsh": Uncertainty(payload=100.0, disturbance_force=30.0, disturbance_moment=5.0,
                         disturbance_freq=0.2, actuator_lag=0.02, command_latency=0.03,
                         odom_period=0.1, odom_noise_xy=0.002, odom_noise_theta=0.002, seed=1),
    # Found by study (`python -m dwmr_stsmc.analysis.study.paper_lab`; README,
    # Robustness): core.paper
    "paper_lab": Uncertainty(**PAPER_LAB),
}


def profile(name: str, **overrides) -> Uncertainty:
    """A named profile of :data:`PROFILES`, with fields overridden by keyword."""
    try:
        base = PROFILES[name]
    except KeyError:
        raise ConfigError(f"unknown profile {name!r}; known: {', '.join(PROFILES)}") from None
    try:
        return replace(base, **overrides)
    except TypeError as err:
        raise ConfigError(f"bad profile override: {err}") from err


class Odometry(NamedTuple):
    """One odometry sample as the robot reports it (pose and wheel-derived velocities)."""

    t: float
    x: float
    y: float
    theta: float
    v: float
    w: float


def nominal_inverse_dynamics(p: PowerbotParams, v: float, w: float, u_v: float, u_w: float):
    """Inverse dynamics (5) ``tau = B^-1 (C eta + M u)`` with the nominal model; (tau_r, tau_l)."""
    m, d = p.mass, p.com_offset
    force = m * u_v - m * d * w * w
    moment = (p.inertia + m * d * d) * u_w + m * d * w * v
    half = 0.5 * p.wheel_radius
    lever = 0.5 * p.track
    return half * (force + moment / lever), half * (force - moment / lever)


def forward_dynamics(m: float, inertia: float, d: float, r: float, lever: float,
                     v: float, w: float, tau_r: float, tau_l: float,
                     force_d: float, moment_d: float) -> tuple[float, float]:
    """Dynamics (2) solved for ``eta'``: ``M^-1 (-C eta + B tau - psi)``."""
    force = (tau_r + tau_l) / r
    moment = lever * (tau_r - tau_l) / r
    return ((force + m * d * w * w - force_d) / m,
            (moment - m * d * w * v - moment_d) / (inertia + m * d * d))


def wheel_friction(u: "Uncertainty", lever: float, v: float, w: float) -> tuple[float, float]:
    """Friction of both wheels as a force along x and a moment about z (part of ``psi``, (3)).

    Each wheel's surface speed ``v +- L w`` meets half the Coulomb force ``c sign(.)``
    (``sign(0) = 0``) and half the viscous ``b (.)``: ``f = c/2 sign(u) + b/2 u``; the pair
    acts as ``f_r + f_l`` along x and ``L (f_r - f_l)`` about z. Straight coasting thus
    decelerates at ``(c + b v) / m``."""
    u_r = v + lever * w
    u_l = v - lever * w
    half_c, half_b = 0.5 * u.friction_coulomb, 0.5 * u.friction_viscous
    f_r = half_c * sign(u_r) + half_b * u_r
    f_l = half_c * sign(u_l) + half_b * u_l
    return f_r + f_l, lever * (f_r - f_l)


@dataclass
class _PD:
    """PD with filtered derivative (7), ``C(s) = kp + kd N s / (s + N)``, backward Euler."""

    kp: float
    kd: float
    n: float
    period: float
    d: float = 0.0
    last: float = 0.0  # the robot starts at rest on a zero command

    def __call__(self, err: float) -> float:
        self.d = (self.d + self.kd * self.n * (err - self.last)) / (1.0 + self.n * self.period)
        self.last = err
        return self.kp * err + self.d


@dataclass
class Powerbot:
    """Stateful wrapper that owns the robot's time and steps its 5 ms loop.

    ``command(t, v, w)`` queues a velocity command issued at ``t``; ``advance(t_end)``
    runs velocity loops up to ``t_end``; ``take_odometry()`` returns the odometry samples
    produced since the last call. Non-finite commands are treated as a stop. ``pose`` is
    the start pose before the uncertainty's start offset; ``odom_pose`` is the pose the
    odometry dead-reckons (the true ``pose`` unless slip or a mis-calibration drifts it).
    """

    params: PowerbotParams = field(default_factory=PowerbotParams)
    uncertainty: Uncertainty = field(default_factory=Uncertainty)
    pose: Pose = Pose(0.0, 0.0, 0.0)
    t: float = 0.0

    def __post_init__(self) -> None:
        p, u = self.params, self.uncertainty
        self.v = 0.0
        self.w = 0.0
        self.tau = [0.0, 0.0]  # actual (lagged, saturated) wheel torques
        self.cmd = (0.0, 0.0)
        self.last_command_t = -math.inf
        self._queue: deque = deque()
        self._pd_v = _PD(p.kp_v, p.kd_v, p.n_v, p.loop_period)
        self._pd_w = _PD(p.kp_w, p.kd_w, p.n_w, p.loop_period)
        self._rng = random.Random(u.seed)
        self._odom: list[Odometry] = []
        self._next_odom = self.t + u.odom_period
        self._loops = 0
        self._t0 = self.t
        # True model: payload as a box of PAYLOAD_FOOTPRINT on the centre of mass.
        self.true_mass = p.mass + u.payload
        self.true_inertia = p.inertia + u.payload * (PAYLOAD_FOOTPRINT[0] ** 2
                                                     + PAYLOAD_FOOTPRINT[1] ** 2) / 12.0
        self.true_com = p.com_offset * p.mass / self.true_mass
        self.saturated_loops = 0
        self.lag_gain = (1.0 if u.actuator_lag <= 0.0
                         else 1.0 - math.exp(-p.loop_period / u.actuator_lag))
        if u.start_offset_x or u.start_offset_y or u.start_offset_theta:
            self.pose = Pose(self.pose.x + u.start_offset_x, self.pose.y + u.start_offset_y,
                             wrap_angle(self.pose.theta + u.start_offset_theta))
        self.odom_pose = self.pose
        # Derived constants of the uncertainties (read by the batch engine too).
        self.torque_limit = p.torque_max * (1.0 - u.torque_reduction)  # N m per wheel
        self.slip_keep = 1.0 - u.wheel_slip                    # body speed / wheels' speed
        self.odom_gain_v = 1.0 + u.odom_radius_error           # odometry's v / wheels' v
        self.odom_gain_w = (1.0 + u.odom_radius_error) / (1.0 + u.odom_track_error)
        self._friction = u.friction_coulomb > 0.0 or u.friction_viscous > 0.0
        self._drifts = bool(u.wheel_slip or u.odom_radius_error or u.odom_track_error)
        self._odom.append(self._measure())  # the first SIP packet: the pose at start

    def command(self, t: float, v: float, w: float) -> None:
        """Queue command ``(v, w)`` issued at time ``t``; it acts after the latency."""
        if not (math.isfinite(v) and math.isfinite(w)):
            v = w = 0.0
        self._queue.append((t + self.uncertainty.command_latency, v, w, t))

    def advance(self, t_end: float) -> None:
        """Run velocity loops while the next loop instant is at or before ``t_end``."""
        period = self.params.loop_period
        while self._t0 + (self._loops + 1) * period <= t_end + 1e-9:
            self._loop()

    def take_odometry(self) -> list[Odometry]:
        out, self._odom = self._odom, []
        return out

    def _loop(self) -> None:
        t = self.t
        self.firmware_step(t)
        self.dynamics_step(t)
        self._loops += 1
        self.t = self._t0 + self._loops * self.params.loop_period
        if self.t + 1e-9 >= self._next_odom:
            self._odom.append(self._measure())
            self._next_odom += self.uncertainty.odom_period
            if self._next_odom < self.t + 1e-9:  # period shorter than the loop
                self._next_odom = self.t + self.uncertainty.odom_period

    def firmware_step(self, t: float) -> None:
        """The firmware's part of the 5 ms loop at ``t``: the command due (latency, watchdog,
        clamp), the PD (7) on the encoders' ``(v, w)``, the inverse dynamics (5) with the
        nominal model, the torque limit and the actuator lag; the result is :attr:`tau`."""
        p = self.params
        while self._queue and self._queue[0][0] <= t + 1e-9:
            _, v_c, w_c, issued = self._queue.popleft()
            self.cmd = (v_c, w_c)
            self.last_command_t = issued
        if t - self.last_command_t > p.command_timeout:
            self.cmd = (0.0, 0.0)
        v_c = saturate(self.cmd[0], p.v_max)
        w_c = saturate(self.cmd[1], p.w_max)
        # Velocity loop: PD (7) on the velocity error, inverse dynamics (5), nominal model.
        u_v = self._pd_v(v_c - self.v)
        u_w = self._pd_w(w_c - self.w)
        tau_r, tau_l = nominal_inverse_dynamics(p, self.v, self.w, u_v, u_w)
        tmax = self.torque_limit
        if abs(tau_r) > tmax or abs(tau_l) > tmax:
            self.saturated_loops += 1
        tau_r = saturate(tau_r, tmax)
        tau_l = saturate(tau_l, tmax)
        g = self.lag_gain
        self.tau[0] += g * (tau_r - self.tau[0])
        self.tau[1] += g * (tau_l - self.tau[1])

    def disturbance(self, t: float) -> tuple[float, float]:
        """The injected part of ``psi`` (3) at ``t``: the disturbance, opposing motion along
        x, and its moment about z, plus the wheels' friction; ``(force, moment)``."""
        p, u = self.params, self.uncertainty
        scale = (1.0 if u.disturbance_freq <= 0.0
                 else math.sin(2.0 * math.pi * u.disturbance_freq * t))
        force_d = u.disturbance_force * scale * (1.0 if self.v >= 0.0 else -1.0)
        moment_d = u.disturbance_moment * scale
        if self._friction:
            force_f, moment_f = wheel_friction(u, 0.5 * p.track, self.v, self.w)
            force_d += force_f
            moment_d += moment_f
        return force_d, moment_d

    def dynamics_step(self, t: float) -> None:
        """The body's part of the loop: dynamics (2) under :attr:`tau` and
        :meth:`disturbance` over one period, then the true and the odometry's pose."""
        p = self.params
        period = p.loop_period
        force_d, moment_d = self.disturbance(t)
        dv, dw = forward_dynamics(self.true_mass, self.true_inertia, self.true_com,
                                  p.wheel_radius, 0.5 * p.track, self.v, self.w,
                                  self.tau[0], self.tau[1], force_d, moment_d)
        v0, w0 = self.v, self.w
        self.v = v0 + dv * period
        self.w = w0 + dw * period
        v_mid, w_mid = 0.5 * (v0 + self.v), 0.5 * (w0 + self.w)  # wheels' (encoders') twist
        if self._drifts:
            keep = self.slip_keep
            self.pose = unicycle_step(self.pose, keep * v_mid, keep * w_mid, period)
            self.odom_pose = unicycle_step(self.odom_pose, self.odom_gain_v * v_mid,
                                           self.odom_gain_w * w_mid, period)
        else:
            self.pose = self.odom_pose = unicycle_step(self.pose, v_mid, w_mid, period)

    def _measure(self) -> Odometry:
        """Odometry as the robot reports it: its own pose (:attr:`odom_pose`), noisy and
        quantised, and the encoders' velocities through its calibration."""
        u = self.uncertainty
        x, y, th = self.odom_pose
        if u.odom_noise_xy > 0.0:
            x += self._rng.gauss(0.0, u.odom_noise_xy)
            y += self._rng.gauss(0.0, u.odom_noise_xy)
        if u.odom_noise_theta > 0.0:
            th += self._rng.gauss(0.0, u.odom_noise_theta)
        if u.odom_quant_xy > 0.0:
            q = u.odom_quant_xy
            x, y = round(x / q) * q, round(y / q) * q
        if u.odom_quant_theta > 0.0:
            q = u.odom_quant_theta
            th = round(th / q) * q
        return Odometry(self.t, x, y, wrap_angle(th), self.odom_gain_v * self.v,
                        self.odom_gain_w * self.w)


# --- what each parameter means and allows (the simulator node's parameters, --set) --------

_POWERBOT_DOC = {
    "mass": ("robot mass without payload, kg", 1.0, 1000.0),
    "inertia": ("moment of inertia about z at the centre of mass, kg m^2", 0.01, 1000.0),
    "wheel_radius": ("wheel radius, m (not published; this package's choice)", 0.01, 1.0),
    "track": ("distance between the wheels, m", 0.05, 5.0),
    "com_offset": ("centre of mass ahead of the axle, m", -1.0, 1.0),
    "torque_max": ("motor torque limit per wheel, N m", 0.01, 1000.0),
    "v_max": ("linear velocity limit of the firmware, m/s", 1e-3, 10.0),
    "w_max": ("angular velocity limit of the firmware, rad/s", 1e-3, 20.0),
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
    # Effects (2) lacks; ranges from UNCERTAINTY_RANGES, which the dataclass checks too.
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


def _table(record, docs: dict) -> dict:
    from dwmr_stsmc.core.params import Param

    defaults = record()
    out = {}
    for f in fields(record):
        doc, low, high = docs[f.name]
        default = getattr(defaults, f.name)
        out[f.name] = Param(int(default) if isinstance(default, int) else float(default),
                            doc, low, high)
    return out


POWERBOT_PARAMETERS = _table(PowerbotParams, _POWERBOT_DOC)   # defaults: the Powerbot's
UNCERTAINTY_PARAMETERS = _table(Uncertainty, _UNCERTAINTY_DOC)  # defaults: profile nominal
