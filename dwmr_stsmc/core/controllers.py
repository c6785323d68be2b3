"""Kinematic controllers: sliding surfaces (12), STSMC (25), FOSMC-BL (27), Kanayama (1990).

Each controller turns the tracking error (10) and the reference sample into a velocity
command ``eta_c = (v_c, w_c)``. One interface, :class:`Controller`, so nodes and tools swap
them by name through :func:`make_controller`. Gains, limits and options are described in
:data:`PARAMETERS`, the one table that nodes, tools and validation read; a controller is
built from the typed record of its kind (:class:`StsmcGains`, :class:`FosmcBlGains`,
:class:`KanayamaGains`: only the parameters that kind uses, modes as ``Literal``).

Discretisation (choices the paper leaves open; docs/design.md): the controller is sampled
with zero-order hold; integral terms are stepped with the real elapsed time ``dt``;
``sign(0) = 0``; outputs are saturated to the platform limits and the integral terms are
frozen while that would wind them up.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import ClassVar, Literal, NamedTuple, Union

from dwmr_stsmc.core.errors import ConfigError, NonFiniteInputError
from dwmr_stsmc.core.geometry import TrackingError, saturate, sign
from dwmr_stsmc.core.params import Param, coerce
from dwmr_stsmc.core.plant import PowerbotParams
from dwmr_stsmc.core.trajectories import RefSample


class CommandBox(NamedTuple):
    """The commands admissible at one step: ``v_lo <= v_c <= v_hi``, ``w_lo <= w_c <= w_hi``."""

    v_lo: float
    v_hi: float
    w_lo: float
    w_hi: float


class ControlOutput(NamedTuple):
    """One controller step: limited command, raw command and internal states."""

    v: float
    w: float
    v_raw: float
    w_raw: float
    sigma_v: float
    sigma_w: float
    int_v: float
    int_w: float


POWERBOT_V_MAX = PowerbotParams.v_max   # m/s, the robot's limits (core.plant)
POWERBOT_W_MAX = PowerbotParams.w_max   # rad/s

# Gains of the paper's experiments (Section 4.2). Ranges are what the theory needs
# (k1, k3 > 0 by Theorem 2 and Remark 3; STSMC and FOSMC-BL gains > 0) with generous tops.
PARAMETERS: dict[str, Param] = {
    "k1": Param(1.0, "sigma_v = k1 x_e (12); > 0 (Remark 3)", 1e-6, 100.0),
    "k2": Param(5.0, "sigma_w = k2 y_e + k3 sin(theta_e/2) (12); |k2| > 0, its sign "
                     "must match v_r (Theorem 2) unless k2_sign_rule", -100.0, 100.0),
    "k3": Param(2.0, "sigma_w gain on sin(theta_e/2) (12); > 0 (Theorem 2)", 1e-6, 100.0),
    "k2_sign_rule": Param(True, "give k2 the sign of v_r (Theorem 2), so backward "
                                "trajectories work with a positive k2"),
    "a_v": Param(0.7, "STSMC proportional gain of the v channel (25)", 1e-6, 100.0),
    "b_v": Param(0.1, "STSMC integral gain of the v channel (25)", 1e-6, 100.0),
    "a_w": Param(0.5, "STSMC proportional gain of the w channel (25)", 1e-6, 100.0),
    "b_w": Param(0.1, "STSMC integral gain of the w channel (25)", 1e-6, 100.0),
    "rho_v": Param(1.0, "FOSMC-BL gain of the v channel (27), m/s", 1e-6, 100.0),
    "rho_w": Param(1.0, "FOSMC-BL gain of the w channel (27), rad/s", 1e-6, 100.0),
    "eps_v": Param(0.1, "FOSMC-BL boundary layer, v channel (27); 0: pure switching", 0.0, 100.0),
    "eps_w": Param(0.1, "FOSMC-BL boundary layer, w channel (27); 0: pure switching", 0.0, 100.0),
    "kx": Param(2.0, "Kanayama 1990 gain on x_e, 1/s", 1e-6, 100.0),
    "ky": Param(4.0, "Kanayama 1990 gain on y_e, 1/m^2", 1e-6, 1000.0),
    "ktheta": Param(4.0, "Kanayama 1990 gain on sin(theta_e), 1/m", 1e-6, 100.0),
    "v_max": Param(POWERBOT_V_MAX, "linear velocity limit, m/s (Powerbot: 2.1)", 1e-3, 10.0),
    "w_max": Param(POWERBOT_W_MAX, "angular velocity limit, rad/s (Powerbot: 5.24)", 1e-3, 20.0),
    # Rate limits of the command (a choice of this package; the paper has none). The
    # defaults lie above what tracking C1 and C2 asks of any controller, nominal or harsh
    # (at most 7.7 m/s^2 and 21 rad/s^2 measured), so Table 1 is unchanged; they bound a
    # lurch: after a (re)start the command ramps from the robot's own velocity.
    "accel_v_max": Param(8.0, "largest rate of change of v_c, m/s^2 (a safety stop to "
                              "zero is immediate)", 1e-3, 1e4),
    "accel_w_max": Param(25.0, "largest rate of change of w_c, rad/s^2 (a safety stop to "
                               "zero is immediate)", 1e-3, 1e4),
    "feedforward": Param("reference", "STSMC velocity feed-forward added to (25): none (the "
                         "paper's printed law) or reference (v_r cos theta_e, w_r); FOSMC-BL "
                         "has its own (feedforward_bl)", choices=("none", "reference")),
    "feedforward_bl": Param("none", "FOSMC-BL feed-forward added to (27): none (the printed "
                            "law) or reference (as STSMC's)", choices=("none", "reference")),
    "feedforward_kanayama": Param("reference", "Kanayama's v_r cos theta_e and w_r: reference "
                                  "(the 1990 law) or none", choices=("none", "reference")),
    "integral_init": Param("zero", "STSMC integral terms at start or reset: zero, or "
                           "reference (v_2 = v_r, w_2 = w_r at the first step)",
                           choices=("zero", "reference")),
}

CONTROLLER_KINDS = ("stsmc", "fosmc_bl", "kanayama")

# The paper's printed control laws, with none of this package's options: what the
# README calls the textbook form.
TEXTBOOK_OPTIONS = {"feedforward": "none", "integral_init": "zero"}


def _check_k2(k2: float) -> None:
    if abs(k2) < 1e-6:
        raise ConfigError("k2 must be non-zero (Theorem 2)")


def validate_params(params: dict) -> dict:
    """Every controller parameter (defaults filled in) checked against :data:`PARAMETERS`,
    or :class:`ConfigError`: the flat form the nodes declare."""
    unknown = set(params) - set(PARAMETERS)
    if unknown:
        raise ConfigError(f"unknown controller parameter(s): {', '.join(sorted(unknown))}")
    out = {name: coerce(name, spec, params.get(name, spec.default))
           for name, spec in PARAMETERS.items()}
    _check_k2(out["k2"])
    return out


Feedforward = Literal["none", "reference"]
IntegralInit = Literal["zero", "reference"]


def _default(name: str):
    return PARAMETERS[name].default


@dataclass(frozen=True)
class CommandLimits:
    """What every controller kind uses: the command's limits and rate limits. Each field of
    a gains record is checked against :data:`PARAMETERS` on construction."""

    kind: ClassVar[str] = ""
    v_max: float = _default("v_max")
    w_max: float = _default("w_max")
    accel_v_max: float = _default("accel_v_max")
    accel_w_max: float = _default("accel_w_max")

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, coerce(f.name, PARAMETERS[f.name],
                                                    getattr(self, f.name)))
        if hasattr(self, "k2"):
            _check_k2(self.k2)


@dataclass(frozen=True)
class SurfaceGains(CommandLimits):
    """The sliding surfaces (12) and Theorem 2's sign rule."""

    k1: float = _default("k1")
    k2: float = _default("k2")
    k3: float = _default("k3")
    k2_sign_rule: bool = _default("k2_sign_rule")


@dataclass(frozen=True)
class StsmcGains(SurfaceGains):
    """STSMC (25) on the surfaces (12), and this package's two options."""

    kind: ClassVar[str] = "stsmc"
    a_v: float = _default("a_v")
    b_v: float = _default("b_v")
    a_w: float = _default("a_w")
    b_w: float = _default("b_w")
    feedforward: Feedforward = _default("feedforward")
    integral_init: IntegralInit = _default("integral_init")


@dataclass(frozen=True)
class FosmcBlGains(SurfaceGains):
    """FOSMC with boundary layer (27) on the surfaces (12)."""

    kind: ClassVar[str] = "fosmc_bl"
    rho_v: float = _default("rho_v")
    rho_w: float = _default("rho_w")
    eps_v: float = _default("eps_v")
    eps_w: float = _default("eps_w")
    feedforward_bl: Feedforward = _default("feedforward_bl")


@dataclass(frozen=True)
class KanayamaGains(CommandLimits):
    """Kanayama 1990 (no sliding surface)."""

    kind: ClassVar[str] = "kanayama"
    kx: float = _default("kx")
    ky: float = _default("ky")
    ktheta: float = _default("ktheta")
    feedforward_kanayama: Feedforward = _default("feedforward_kanayama")


Gains = Union[StsmcGains, FosmcBlGains, KanayamaGains]
GAINS: dict[str, type] = {g.kind: g for g in (StsmcGains, FosmcBlGains, KanayamaGains)}


def controller_kind(kind: str) -> str:
    """``kind`` normalised (``FOSMC-BL`` is ``fosmc_bl``), or :class:`ConfigError`."""
    key = kind.strip().lower().replace("-", "_")
    if key not in GAINS:
        raise ConfigError(f"unknown controller {kind!r}; known: {', '.join(CONTROLLER_KINDS)}")
    return key


def gains_for(kind: str, params=None) -> Gains:
    """The typed gains of ``kind`` from flat parameters (names of :data:`PARAMETERS`; those
    another kind uses are ignored, unknown names are a :class:`ConfigError`)."""
    params = dict(params or {})
    unknown = set(params) - set(PARAMETERS)
    if unknown:
        raise ConfigError(f"unknown controller parameter(s): {', '.join(sorted(unknown))}")
    record = GAINS[controller_kind(kind)]
    names = {f.name for f in fields(record)}
    return record(**{k: v for k, v in params.items() if k in names})


def check_k2_direction(k2: float, direction: int, sign_rule: bool) -> None:
    """Theorem 2: without the sign rule, ``k2`` must carry the sign of ``v_r``."""
    if not sign_rule and direction * k2 < 0:
        way = "forward" if direction > 0 else "backward"
        raise ConfigError(f"k2 = {k2} has the wrong sign for a {way} trajectory (Theorem 2); "
                          "flip it or enable k2_sign_rule")


def sliding_surfaces(err: TrackingError, k1: float, k2: float, k3: float) -> tuple[float, float]:
    """Sliding surfaces (12): ``sigma_v = k1 x_e``, ``sigma_w = k2 y_e + k3 sin(theta_e / 2)``."""
    return k1 * err.x_e, k2 * err.y_e + k3 * math.sin(0.5 * err.theta_e)


def g_w(k2: float, k3: float, x_e: float, theta_e: float) -> float:
    """``G_w`` of (15), ``k2 x_e + (k3/2) cos(theta_e / 2)``: ``d sigma_w / d w_c = -G_w``."""
    return k2 * x_e + 0.5 * k3 * math.cos(0.5 * theta_e)


def k2_for_direction(k2: float, v_r: float, sign_rule: bool = True) -> float:
    """Theorem 2: ``k2`` must carry the sign of ``v_r``. With ``sign_rule`` it is given that
    sign (``v_r = 0`` keeps the forward sign); without, ``k2`` is used as it is."""
    if sign_rule:
        return -abs(k2) if v_r < 0.0 else abs(k2)
    return k2


def equivalent_control(err: TrackingError, v_r: float, w_r: float,
                       k2: float, k3: float) -> tuple[float, float]:
    """Equivalent control (14) that keeps ``sigma' = 0``, with ``G_w`` of (15)."""
    half = 0.5 * err.theta_e
    w_eq = (0.5 * (k3 * math.cos(half) * w_r + 2.0 * k2 * math.sin(err.theta_e) * v_r)
            / g_w(k2, k3, err.x_e, err.theta_e))
    return w_eq * err.y_e + math.cos(err.theta_e) * v_r, w_eq


def sliding_mode_rate(theta_e: float, v_r: float, k2: float, k3: float) -> float:
    """Sliding-mode dynamics (13): ``theta_e' = -2 k2 sin(theta_e) v_r / (k3 cos(theta_e/2))``.

    At ``theta_e = +-pi`` the limit (18) ``-+4 k2 v_r / k3`` is returned.
    """
    c = math.cos(0.5 * theta_e)
    if abs(c) < 1e-12:
        return -math.copysign(4.0 * k2 * v_r / k3, theta_e)
    return -2.0 * k2 * math.sin(theta_e) * v_r / (k3 * c)


def super_twisting(sigma: float, a: float) -> float:
    """The continuous term of (25): ``a |sigma|^(1/2) sign(sigma)``."""
    return a * math.sqrt(abs(sigma)) * sign(sigma)


def boundary_layer(sigma: float, rho: float, eps: float) -> float:
    """FOSMC with boundary layer (27): ``rho sigma / (|sigma| + eps)``; eps = 0: rho sign(sigma)."""
    if eps == 0.0 or math.isinf(sigma):  # no layer; or a surface that overflowed: the
        return rho * sign(sigma)          # law's limit, not inf / inf
    return rho * sigma / (abs(sigma) + eps)


def kanayama_law(err: TrackingError, v_r: float, w_r: float,
                 kx: float, ky: float, ktheta: float) -> tuple[float, float]:
    """Kanayama et al. 1990: ``v = v_r cos theta_e + kx x_e``,
    ``w = w_r + v_r ky y_e + |v_r| ktheta sin theta_e``.

    The paper prints ``v_r ktheta``; its Lyapunov function
    ``(x_e^2 + y_e^2)/2 + (1 - cos theta_e)/ky`` decreases for either direction only with
    ``|v_r|`` there, this package's counterpart of Theorem 2's sign rule.
    """
    return (v_r * math.cos(err.theta_e) + kx * err.x_e,
            w_r + v_r * ky * err.y_e + abs(v_r) * ktheta * math.sin(err.theta_e))


def _window(prev: float, limit: float, accel: float, dt: float) -> tuple[float, float]:
    """``[-limit, limit]`` intersected with ``prev +- accel dt`` (``prev`` clipped first)."""
    prev = saturate(prev, limit)
    step = accel * dt
    return max(-limit, prev - step), min(limit, prev + step)


class Controller:
    """Base of the kinematic controllers: limits, the k2 sign rule, one step.

    Built from its kind's gains record (:attr:`gains`); ``step(err, ref, dt)`` returns a
    :class:`ControlOutput`; ``reset()`` clears any state.
    """

    kind = "base"

    def __init__(self, gains: Gains) -> None:
        if gains.kind != self.kind:
            raise ConfigError(f"{type(gains).__name__} is not the gains of {self.kind}")
        self.gains = gains
        self.reset()

    @property
    def p(self) -> dict:
        """The gains by name (a copy; for display and parameter services)."""
        return asdict(self.gains)

    def k2_conflicts(self, direction: int) -> bool:
        """Theorem 2 without the sign rule: ``k2`` of the wrong sign for ``direction``."""
        g = self.gains
        return isinstance(g, SurfaceGains) and not g.k2_sign_rule and g.k2 * direction < 0

    def reset(self) -> None:
        self.int_v = 0.0
        self.int_w = 0.0
        self._started = False

    def magnitude_box(self) -> CommandBox:
        """The platform limits ``|v_c| <= v_max``, ``|w_c| <= w_max``."""
        g = self.gains
        return CommandBox(-g.v_max, g.v_max, -g.w_max, g.w_max)

    def rate_box(self, prev_v: float, prev_w: float, dt: float) -> CommandBox:
        """The limits and the rate limits: within ``accel_*_max dt`` of the previous
        command ``(prev_v, prev_w)`` (after a (re)start: the robot's measured velocity)."""
        g = self.gains
        return CommandBox(*_window(prev_v, g.v_max, g.accel_v_max, dt),
                          *_window(prev_w, g.w_max, g.accel_w_max, dt))

    def surfaces(self, err: TrackingError, v_r: float) -> tuple[float, float]:
        """The sliding surfaces (12), ``k2`` by Theorem 2's rule (:func:`k2_for_direction`);
        NaN for a law without them."""
        g = self.gains
        if not isinstance(g, SurfaceGains):
            return math.nan, math.nan
        return sliding_surfaces(err, g.k1, k2_for_direction(g.k2, v_r, g.k2_sign_rule), g.k3)

    def step(self, err: TrackingError, ref: RefSample, dt: float, *,
             box: CommandBox | None = None, integrate: bool = True) -> ControlOutput:
        """One step over ``dt``; the command is clipped into ``box`` (default: the platform
        limits, :meth:`magnitude_box`; the closed loops pass :meth:`rate_box`), and the
        integral terms do not wind up against it. ``integrate=False`` computes the law with
        the integral terms as they are and leaves them there (they are stepped over 0 s)."""
        values = (*err, ref.v, ref.w, dt)
        if not all(math.isfinite(x) for x in values):
            raise NonFiniteInputError(f"{self.kind}: non-finite input {values!r}")
        if dt < 0.0:
            raise NonFiniteInputError(f"{self.kind}: negative time step {dt!r}")
        box = self.magnitude_box() if box is None else box
        sigma_v, sigma_w = self.surfaces(err, ref.v)
        v_raw, w_raw = self._law(err, ref, sigma_v, sigma_w, dt if integrate else 0.0, box)
        if math.isnan(v_raw) or math.isnan(w_raw):
            # Terms that overflowed in opposite directions: no command follows from them
            # (and the limits below would turn NaN into +v_max).
            raise NonFiniteInputError(f"{self.kind}: no finite command for input {values!r}")
        return ControlOutput(max(box.v_lo, min(box.v_hi, v_raw)),
                             max(box.w_lo, min(box.w_hi, w_raw)),
                             v_raw, w_raw, sigma_v, sigma_w, self.int_v, self.int_w)

    def _feedforward(self, err: TrackingError, ref: RefSample) -> tuple[float, float]:
        if self.gains.feedforward == "reference":
            return ref.v * math.cos(err.theta_e), ref.w
        return 0.0, 0.0

    def _law(self, err, ref, sigma_v, sigma_w, dt, box):  # pragma: no cover - abstract
        raise NotImplementedError


class Stsmc(Controller):
    """Super-twisting controller (25), Levant's algorithm on each surface.

    ``v_c = a_v |sigma_v|^(1/2) sign(sigma_v) + v_2``, ``dv_2/dt = b_v sign(sigma_v)``, and
    the same for ``w`` with ``sigma_w`` (the paper prints ``v_2 = b_v sign(y_1)``; it is
    the integral term). Options of this package (see :data:`PARAMETERS`): a reference
    feed-forward added to ``v_c``, ``w_c``, and the initial value of ``v_2``, ``w_2``.
    Anti-wind-up: an integral step that would push an output held at the edge of the
    command box (the limits, or the rate limits) further out is skipped.
    """

    kind = "stsmc"

    def _law(self, err, ref, sigma_v, sigma_w, dt, box):
        g = self.gains
        if not self._started:
            self._started = True
            if g.integral_init == "reference":
                ff_v, ff_w = self._feedforward(err, ref)
                # Clipped like every later integral state (a huge v_r less a feed-forward
                # of the other sign would overflow to inf).
                self.int_v = saturate(ref.v - ff_v, g.v_max)
                self.int_w = saturate(ref.w - ff_w, g.w_max)
        ff_v, ff_w = self._feedforward(err, ref)
        v_raw = ff_v + super_twisting(sigma_v, g.a_v) + self.int_v
        w_raw = ff_w + super_twisting(sigma_w, g.a_w) + self.int_w
        self.int_v = self._integrate(self.int_v, g.b_v * sign(sigma_v), dt, v_raw,
                                     box.v_lo, box.v_hi, g.v_max)
        self.int_w = self._integrate(self.int_w, g.b_w * sign(sigma_w), dt, w_raw,
                                     box.w_lo, box.w_hi, g.w_max)
        return v_raw, w_raw

    @staticmethod
    def _integrate(state: float, rate: float, dt: float, raw: float, lo: float, hi: float,
                   limit: float) -> float:
        """Euler step of an integral term, frozen while it would deepen saturation
        (``raw`` at or beyond the edge of ``[lo, hi]`` it pushes towards)."""
        if (raw >= hi and rate > 0.0) or (raw <= lo and rate < 0.0):
            return state
        return saturate(state + rate * dt, limit)


class FosmcBl(Controller):
    """First-order sliding mode with boundary layer (27), the paper's baseline.

    The paper prints ``y_2`` in the ``w`` line; the ``w``-channel surface ``sigma_w`` is meant.
    """

    kind = "fosmc_bl"

    def _law(self, err, ref, sigma_v, sigma_w, dt, box):
        g = self.gains
        v, w = boundary_layer(sigma_v, g.rho_v, g.eps_v), boundary_layer(sigma_w, g.rho_w, g.eps_w)
        if g.feedforward_bl == "reference":
            return ref.v * math.cos(err.theta_e) + v, ref.w + w
        return v, w


class Kanayama(Controller):
    """Kanayama, Kimura, Miyazaki, Noguchi 1990, the classic tracking law (a second baseline)."""

    kind = "kanayama"

    def _law(self, err, ref, sigma_v, sigma_w, dt, box):
        g = self.gains
        if g.feedforward_kanayama == "none":    # the law's feedback terms alone
            return g.kx * err.x_e, ref.v * g.ky * err.y_e + abs(ref.v) * g.ktheta * math.sin(
                err.theta_e)
        return kanayama_law(err, ref.v, ref.w, g.kx, g.ky, g.ktheta)


_KINDS = {cls.kind: cls for cls in (Stsmc, FosmcBl, Kanayama)}


def controller_for(gains: Gains) -> Controller:
    """The controller of a gains record."""
    return _KINDS[gains.kind](gains)


def make_controller(kind: str, **params) -> Controller:
    """Build a controller by kind (``stsmc``, ``fosmc_bl``, ``kanayama``) from flat parameters
    (:func:`gains_for`)."""
    return controller_for(gains_for(kind, params))
