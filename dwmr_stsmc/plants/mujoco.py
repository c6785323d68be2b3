"""The Powerbot in MuJoCo: the same firmware as the emulated plant, on contact physics.

:class:`MujocoPowerbot` is a :class:`dwmr_stsmc.core.plant.Powerbot` whose body is a MuJoCo
model instead of the dynamics (2): the firmware's part of each 5 ms loop (command latency,
watchdog, the PD (7), the nominal inverse dynamics (5), the torque limit reduced by battery
sag, the actuator lag) and the odometry's noise and quantisation are the emulated plant's
own code; the wheel torques it computes drive the two hinge joints of the model, and the
injected ``psi`` (disturbance, wheel friction) pushes on the chassis. What (2) leaves out
comes from contact: the tyres may slip, the casters carry load, a ramp pulls back.

* ``v, w`` are what the encoders measure: the wheel joints' angle change over the loop.
* ``odom_pose`` is dead-reckoned from those angle changes every loop (through the
  odometry's calibration errors), reported at the odometry period, noisy and quantised.
* ``pose`` is the truth: the chassis body's frame, at the middle of the wheel axle.

The model is generated from :class:`~dwmr_stsmc.core.plant.PowerbotParams` (mass, inertia,
centre of mass, wheel radius, track, torque limit), so both plants read one source;
:func:`mjcf` returns its XML. :class:`World` is the floor: friction, a ramp, a bump, a
low-friction patch. ``mujoco`` is imported inside the functions that need it (the extra
``mujoco``); without it they raise a :class:`ConfigError` naming the extra.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

from dwmr_stsmc.core.errors import ConfigError
from dwmr_stsmc.core.geometry import Pose, unicycle_step, wrap_angle
from dwmr_stsmc.core.plant import PAYLOAD_FOOTPRINT, Powerbot, PowerbotParams

GRAVITY = 9.81  # m/s^2, MuJoCo's default gravity, set explicitly in the model

# --- figures of the robot beside PowerbotParams' ---------------------------------------
# Public Powerbot URDF (github.com/MobileRobots/amr-ros-config,
# description/urdf/powerbot.urdf.xacro): a base box of 0.900 x 0.680 x 0.480 m whose
# bottom is base_height_offset = 0.07 m above the floor, and the roll and pitch inertia of
# the base, ixx = 5.652, iyy = 5.669 kg m^2 (izz = 3.683 is PowerbotParams.inertia). Its
# products of inertia refer to an inertial origin placed off the box and are left out.
BASE_BOX = (0.900, 0.680, 0.480)
BASE_CLEARANCE = 0.07
BASE_IXX, BASE_IYY = 5.652, 5.669
# Centre of mass 0.31 m above the floor: the middle of the base box (the URDF's inertial
# origin is half the box's height above base_link, base_link 0.07 m above the footprint).
COM_HEIGHT = BASE_CLEARANCE + 0.5 * BASE_BOX[2]
# ARIA's powerbot.p (github.com/reedhedges/AriaCoda, params/powerbot.p): RobotLengthFront
# 369 mm and RobotLengthRear 542 mm from the centre of rotation (the axle's middle), so the
# body's middle is 86.5 mm behind the axle; that places the box (the URDF's visual has it
# 0.1 m behind base_link).
LENGTH_FRONT, LENGTH_REAR = 0.369, 0.542
# No source gives the wheel's mass or width. 1.5 kg (a solid rubber tyre on a hub, taken as
# a uniform disc) and 0.06 m are this package's choice; both wheels are part of
# PowerbotParams.mass, the chassis carries the rest. Their spin inertia (m r^2 / 2 each)
# is what the firmware's nominal model does not know: about 1.5 kg of effective mass
# along x and 3 % of the inertia about z. A motor's rotor inertia is left out.
# The tyre touches the floor at one point, the crown of a sphere of the wheel's radius
# (this package's choice): a rigid cylinder's flat tread scrubs across its whole width in
# every turn (about 10 N m against a turn at 0.3 rad/s), which a flexing tyre does not.
WHEEL_MASS = 1.5
WHEEL_WIDTH = 0.06
# No source gives the casters or a suspension. This package's choice: two passive casters
# on the centre line, 0.1 m inside the front and the rear of the footprint, rigid on the
# chassis, each a frictionless sphere of 0.05 m radius (a swivel caster that turns and
# rolls freely: it carries load and resists nothing along the floor); the drive wheels on
# vertical springs of 10 kN/m, preloaded so that at rest they carry SPRUNG_SHARE of the
# weight, payload included (the centre of mass over the axle, com_offset 0, puts it there;
# with rigid casters a spring of fixed preload would leave a payload's weight to the
# casters and the tyres without its grip), and damped at 500 N s/m. With rigid casters the
# chassis cannot pitch on a flat floor, so the encoders (which count a wheel's turn
# against the chassis) read the wheels' roll; the springs' travel lets the wheels keep
# their grip where a ramp starts, when the front caster is on the slope and the wheels not
# yet (a chassis rigid on all four would lift them off).
CASTER_RADIUS = 0.05
CASTER_X = (LENGTH_FRONT - 0.1, -(LENGTH_REAR - 0.1))
SPRUNG_SHARE = 0.7
# The tyre's contact time constant, s (MuJoCo's default 0.02 scales the contact's stiffness
# by the light sprung wheel's mass and lets it sink 2 mm into the floor, a rolling radius
# 0.7 % short): 5 ms, this package's choice, leaves about 0.1 mm.
TYRE_TIMECONST = 0.005
SUSPENSION_STIFFNESS = 1.0e4
SUSPENSION_DAMPING = 500.0
# Payload: a box of PAYLOAD_FOOTPRINT, 0.1 m tall (this package's choice), on the deck
# above the axle, where the emulated plant puts its mass.
PAYLOAD_HEIGHT = 0.1
# The physics step: 1 ms, five per velocity loop (this package's choice: contact of a
# 120 kg body on tyres is resolved well at 1 kHz, and a loop is a whole number of steps).
# Friction cones are elliptic: MuJoCo's pyramidal ones soften the tangential contact as
# the friction coefficient grows (on C2 the odometry drifted 5 cm at friction 0.6 and
# 50 cm at 2.0), while a tyre that grips should not creep more on a grippier floor.
STEPS_PER_LOOP = 5


@dataclass(frozen=True)
class World:
    """The floor the robot drives on; lengths in m, angles in degrees, along the world's x.

    Friction coefficients are the tyre's on that surface (the casters have none). A ramp
    rises along +x from its foot at ``ramp_x`` for ``ramp_length`` along the slope, then a
    plateau stays at its top; a bump is a half-buried cylinder across the floor at
    ``bump_x``; a patch is a square of side ``patch_size`` centred on
    (``patch_x``, ``patch_y``), a sheet 1 mm thick (so the tyre touches the sheet, not the
    floor under it). A ramp, bump or patch of size 0 is absent.
    """

    # Tyre on a dry hard floor; this package's choice (rubber on concrete is about 0.8-1).
    floor_friction: float = 1.0
    ramp_angle: float = 0.0
    ramp_x: float = 1.0
    ramp_length: float = 5.0
    bump_height: float = 0.0
    bump_x: float = 1.0
    patch_friction: float = 0.1
    patch_size: float = 0.0
    patch_x: float = 0.0
    patch_y: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value):
                raise ConfigError(f"world {f.name} must be a finite number, got {value!r}")
        for name in ("floor_friction", "patch_friction"):
            if getattr(self, name) <= 0.0:
                raise ConfigError(f"world {name} must be > 0, got {getattr(self, name)!r}")
        for name in ("ramp_length", "bump_height", "patch_size"):
            if getattr(self, name) < 0.0:
                raise ConfigError(f"world {name} must be >= 0, got {getattr(self, name)!r}")
        if not 0.0 <= self.ramp_angle < 90.0:
            raise ConfigError(f"world ramp_angle must be in [0, 90) degrees, "
                              f"got {self.ramp_angle!r}")
        if self.bump_height > 0.5 * CASTER_RADIUS:
            raise ConfigError(f"world bump_height must be at most {0.5 * CASTER_RADIUS:g} m "
                              f"(the casters' clearance), got {self.bump_height!r}")

    @classmethod
    def from_mapping(cls, values) -> "World":
        """A world from a mapping of its fields (a parsed world file); an unknown key or a
        value that is no number is an error naming it."""
        if not isinstance(values, dict):
            raise ConfigError(f"a world must be a mapping of fields, got {type(values).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ConfigError(f"unknown world field {unknown[0]!r}; known: "
                              f"{', '.join(sorted(known))}")
        return cls(**{k: float(v) if isinstance(v, int) and not isinstance(v, bool) else v
                      for k, v in values.items()})


def load_world(path) -> World:
    """A :class:`World` from a YAML file of its fields."""
    import yaml

    try:
        with open(path, encoding="utf-8") as f:
            values = yaml.safe_load(f) or {}
    except OSError as err:
        raise ConfigError(f"cannot read world file {path}: {err.strerror}") from None
    except yaml.YAMLError as err:
        raise ConfigError(f"world file {path} is not YAML: {str(err).splitlines()[0]}") from None
    return World.from_mapping(values)


def max_ramp_angle(params: PowerbotParams, mass: float | None = None,
                   torque_limit: float | None = None) -> float:
    """The steepest ramp, degrees, the wheels' torque can hold the robot on:
    ``m g sin(a) = 2 tau_max / r`` (traction and rolling resistance aside)."""
    mass = params.mass if mass is None else mass
    torque = params.torque_max if torque_limit is None else torque_limit
    ratio = 2.0 * torque / params.wheel_radius / (mass * GRAVITY)
    return 90.0 if ratio >= 1.0 else math.degrees(math.asin(ratio))


def check_world(world: World, params: PowerbotParams) -> None:
    """A ramp steeper than the nominal robot (no payload, no sag) can climb is an error."""
    limit = max_ramp_angle(params)
    if world.ramp_length > 0.0 and world.ramp_angle > limit:
        raise ConfigError(f"world ramp_angle = {world.ramp_angle:g} deg is steeper than the "
                          f"nominal Powerbot can climb ({limit:.1f} deg)")


def _mujoco():
    try:
        import mujoco
    except ImportError:
        raise ConfigError("the MuJoCo plant needs the extra 'mujoco': "
                          "pip install -e '.[mujoco]'") from None
    return mujoco


def check_engine() -> None:
    """A :class:`ConfigError` naming the extra to install when ``mujoco`` does not import."""
    _mujoco()


def _f(*values: float) -> str:
    return " ".join(repr(float(v)) for v in values)


def mjcf(params: PowerbotParams, world: World = World(), payload: float = 0.0) -> str:
    """The MJCF model of the Powerbot on ``world`` with ``payload`` kg on its deck.

    The chassis' frame is the middle of the wheel axle at the wheels' height; its mass is
    ``params.mass`` less the wheels', placed so that the whole robot's centre of mass lies
    ``params.com_offset`` ahead of the axle at :data:`COM_HEIGHT`, and its inertia about z
    is chosen so that the whole robot's (wheels included) is ``params.inertia``."""
    r, lever = params.wheel_radius, 0.5 * params.track
    m_wheel = WHEEL_MASS
    # Parts besides the chassis: (mass, x, y, inertia about their own vertical axis).
    wheel_spin = 0.5 * m_wheel * r * r
    wheel_across = m_wheel * (3.0 * r * r + WHEEL_WIDTH ** 2) / 12.0
    parts = [(m_wheel, 0.0, -lever, wheel_across), (m_wheel, 0.0, lever, wheel_across)]
    m_chassis = params.mass - sum(m for m, *_ in parts)
    if m_chassis <= 0.0:
        raise ConfigError(f"plant mass {params.mass:g} kg leaves nothing for the chassis "
                          "beside its wheels")
    d = params.com_offset
    # The chassis' centre of mass puts the whole robot's d ahead of the axle at COM_HEIGHT
    # (the wheels lie at z = 0 of the frame, the axle's height, r above the floor).
    x_chassis = (params.mass * d - sum(m * x for m, x, *_ in parts)) / m_chassis
    z_chassis = params.mass * (COM_HEIGHT - r) / m_chassis
    izz = (params.inertia - sum(own + m * ((x - d) ** 2 + y * y) for m, x, y, own in parts)
           - m_chassis * (x_chassis - d) ** 2)
    if izz <= 0.0:
        raise ConfigError(f"plant inertia {params.inertia:g} kg m^2 is less than the wheels' "
                          "share of it")
    box_x = 0.5 * (LENGTH_FRONT - LENGTH_REAR)
    box_z = BASE_CLEARANCE + 0.5 * BASE_BOX[2] - r
    caster_z = CASTER_RADIUS - r
    casters = "".join(f"""
      <geom name="caster_{name}" type="sphere" size="{CASTER_RADIUS!r}"
            pos="{_f(x, 0, caster_z)}" contype="0" conaffinity="0"/>"""
                      for name, x in (("front", CASTER_X[0]), ("rear", CASTER_X[1])))
    # Each spring's preload: its share of the whole weight, payload included (the payload
    # sits over the axle, on the wheels, as the emulation's does), less its wheel's own.
    preload = (0.5 * SPRUNG_SHARE * (params.mass + payload) - m_wheel) * GRAVITY
    a, b = PAYLOAD_FOOTPRINT
    h = PAYLOAD_HEIGHT
    payload_body = "" if payload <= 0.0 else f"""
      <body name="payload" pos="{_f(0, 0, BASE_CLEARANCE + BASE_BOX[2] + 0.5 * h - r)}">
        <inertial pos="0 0 0" mass="{payload!r}"
                  diaginertia="{_f(payload * (b * b + h * h) / 12, payload * (a * a + h * h) / 12,
                                   payload * (a * a + b * b) / 12)}"/>
        <geom type="box" size="{_f(0.5 * a, 0.5 * b, 0.5 * h)}" contype="0" conaffinity="0"/>
      </body>"""
    surfaces = [("floor", world.floor_friction)]
    geoms = ['<geom name="floor" type="plane" size="0 0 1" contype="0" conaffinity="0"/>']
    if world.ramp_length > 0.0 and world.ramp_angle > 0.0:
        angle = math.radians(world.ramp_angle)
        half, thick = 0.5 * world.ramp_length, 0.05
        top = world.ramp_length * math.sin(angle)
        cx = world.ramp_x + half * math.cos(angle) + thick * math.sin(angle)
        cz = half * math.sin(angle) - thick * math.cos(angle)
        x_top = world.ramp_x + world.ramp_length * math.cos(angle)
        geoms.append(f'<geom name="ramp" type="box" size="{_f(half, 100, thick)}" '
                     f'pos="{_f(cx, 0, cz)}" euler="{_f(0, -angle, 0)}" contype="0" '
                     'conaffinity="0"/>')
        geoms.append(f'<geom name="plateau" type="box" size="{_f(50, 100, 0.5 * top)}" '
                     f'pos="{_f(x_top + 50, 0, 0.5 * top)}" contype="0" conaffinity="0"/>')
        surfaces += [("ramp", world.floor_friction), ("plateau", world.floor_friction)]
    if world.bump_height > 0.0:
        geoms.append(f'<geom name="bump" type="cylinder" size="{_f(world.bump_height, 100)}" '
                     f'pos="{_f(world.bump_x, 0, 0)}" euler="{_f(math.pi / 2, 0, 0)}" '
                     'contype="0" conaffinity="0"/>')
        surfaces.append(("bump", world.floor_friction))
    if world.patch_size > 0.0:
        half = 0.5 * world.patch_size
        geoms.append(f'<geom name="patch" type="box" size="{_f(half, half, 0.0005)}" '
                     f'pos="{_f(world.patch_x, world.patch_y, 0.0005)}" contype="0" '
                     'conaffinity="0"/>')
        surfaces.append(("patch", world.patch_friction))
    # Contacts as explicit pairs, so each surface sets the tyre's friction on it (condim 3:
    # sliding only, the torsional and rolling figures unused) and the casters stay
    # frictionless (condim 1); the chassis touches nothing.
    pairs = []
    for surface, mu in surfaces:
        for wheel in ("wheel_r", "wheel_l"):
            pairs.append(f'<pair geom1="{wheel}" geom2="{surface}" condim="3" '
                         f'friction="{_f(mu, mu, 0.005, 0.0001, 0.0001)}" '
                         f'solref="{_f(TYRE_TIMECONST, 1)}"/>')
        for caster in ("caster_front", "caster_rear"):
            pairs.append(f'<pair geom1="{caster}" geom2="{surface}" condim="1"/>')
    wheels = "".join(f"""
      <body name="wheel_{side}" pos="{_f(0, y, 0)}">
        <joint name="suspension_{side}" type="slide" axis="0 0 1"
               stiffness="{SUSPENSION_STIFFNESS!r}" damping="{SUSPENSION_DAMPING!r}"
               springref="{-preload / SUSPENSION_STIFFNESS!r}"/>
        <joint name="wheel_{side}" type="hinge" axis="0 1 0"/>
        <inertial pos="0 0 0" mass="{m_wheel!r}"
                  diaginertia="{_f(wheel_across, wheel_spin, wheel_across)}"/>
        <geom name="wheel_{side}" type="sphere" size="{r!r}" contype="0" conaffinity="0"/>
      </body>""" for side, y in (("r", -lever), ("l", lever)))
    tmax = params.torque_max
    return f"""<mujoco model="powerbot">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option timestep="{params.loop_period / STEPS_PER_LOOP!r}" gravity="{_f(0, 0, -GRAVITY)}"
          cone="elliptic"/>
  <worldbody>
    {chr(10).join('    ' + g for g in geoms).strip()}
    <body name="chassis" pos="{_f(0, 0, r)}">
      <freejoint name="chassis"/>
      <inertial pos="{_f(x_chassis, 0, z_chassis)}" mass="{m_chassis!r}"
                diaginertia="{_f(BASE_IXX, BASE_IYY, izz)}"/>
      <geom name="base" type="box" size="{_f(*(0.5 * s for s in BASE_BOX))}"
            pos="{_f(box_x, 0, box_z)}" contype="0" conaffinity="0"/>
{casters}{wheels}{payload_body}
    </body>
  </worldbody>
  <contact>
    {chr(10).join('    ' + p for p in pairs).strip()}
  </contact>
  <actuator>
    <motor name="wheel_r" joint="wheel_r" ctrllimited="true" ctrlrange="{_f(-tmax, tmax)}"/>
    <motor name="wheel_l" joint="wheel_l" ctrllimited="true" ctrlrange="{_f(-tmax, tmax)}"/>
  </actuator>
</mujoco>
"""


# Time the robot stands on its wheels before its clock starts, so that it starts at rest
# on the contacts' equilibrium rather than dropping onto them (this package's choice).
SETTLE_S = 0.3


@dataclass
class MujocoPowerbot(Powerbot):
    """The Powerbot's firmware on a MuJoCo body (module docstring); the interface of
    :class:`~dwmr_stsmc.core.plant.Powerbot`, plus :attr:`world` and the largest wheel
    torque MuJoCo applied, :attr:`max_applied_torque`."""

    world: World = field(default_factory=World)

    def __post_init__(self) -> None:
        u = self.uncertainty
        if u.wheel_slip:
            raise ConfigError("uncertainty wheel_slip is the emulated plant's formula; on "
                              "MuJoCo slip comes from contact (lower the world's friction)")
        check_world(self.world, self.params)
        mujoco = _mujoco()
        super().__post_init__()
        self._mj = mujoco
        self.model = mujoco.MjModel.from_xml_string(mjcf(self.params, self.world, u.payload))
        self.data = mujoco.MjData(self.model)
        model, data = self.model, self.data
        self._chassis = model.body("chassis").id
        self._qr = model.jnt_qposadr[model.joint("wheel_r").id]
        self._ql = model.jnt_qposadr[model.joint("wheel_l").id]
        x, y, th = self.pose
        data.qpos[0:7] = (x, y, self.params.wheel_radius,
                          math.cos(0.5 * th), 0.0, 0.0, math.sin(0.5 * th))
        mujoco.mj_step(model, data, nstep=round(SETTLE_S / model.opt.timestep))
        data.qpos[0:2] = (x, y)
        data.qvel[:] = 0.0
        data.time = 0.0
        mujoco.mj_forward(model, data)
        self._angles = (float(data.qpos[self._qr]), float(data.qpos[self._ql]))
        # Views into MjData's fixed buffers, read and written every loop.
        self._xfrc = data.xfrc_applied[self._chassis]
        self._xpos = data.xpos[self._chassis]
        self._xquat = data.xquat[self._chassis]
        self._pushed = False
        self.pose = self._truth()
        self.max_applied_torque = 0.0

    def _truth(self) -> Pose:
        x, y, _ = self._xpos.tolist()
        qw, qx, qy, qz = self._xquat.tolist()
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        return Pose(x, y, wrap_angle(yaw))

    def dynamics_step(self, t: float) -> None:
        """One loop of MuJoCo under :attr:`tau` and the injected ``psi``; the encoders'
        ``(v, w)``, the odometry's dead reckoning and the true pose after it."""
        p = self.params
        period = p.loop_period
        data = self.data
        force_d, moment_d = self.disturbance(t)
        if force_d or moment_d or self._pushed:
            th = self.pose.theta
            self._xfrc[:] = (-force_d * math.cos(th), -force_d * math.sin(th), 0.0,
                             0.0, 0.0, -moment_d)
            self._pushed = bool(force_d or moment_d)
        data.ctrl[:] = self.tau
        self._mj.mj_step(self.model, data, nstep=STEPS_PER_LOOP)
        f_r, f_l = data.actuator_force.tolist()
        applied = max(abs(f_r), abs(f_l))
        if applied > self.max_applied_torque:
            self.max_applied_torque = applied
        qpos = data.qpos
        a_r, a_l = float(qpos[self._qr]), float(qpos[self._ql])
        d_r, d_l = a_r - self._angles[0], a_l - self._angles[1]
        self._angles = (a_r, a_l)
        scale = p.wheel_radius / period
        self.v = 0.5 * scale * (d_r + d_l)
        self.w = scale * (d_r - d_l) / p.track
        self.odom_pose = unicycle_step(self.odom_pose, self.odom_gain_v * self.v,
                                       self.odom_gain_w * self.w, period)
        self.pose = self._truth()


__all__ = ["MujocoPowerbot", "World", "check_engine", "check_world", "load_world",
           "max_ramp_angle", "mjcf"]
