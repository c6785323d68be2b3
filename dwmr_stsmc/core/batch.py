"""Many closed loops at once: :func:`run_closed_loop` vectorised over runs with numpy.

Each of N runs has its own plant parameters, uncertainties (odometry period, latency,
lag, noise seed, friction, ...), controller kind and gains, and trajectory; every state
is an array of shape ``(N,)``. The discretisation is the scalar loop's, operation for
operation and in the same order (``closed_loop.py``, ``plant.py``, ``controllers.py``), so
each run's states, and so its metrics, are bit for bit the scalar core's
(``test/test_core_batch.py``). Only what does not depend on the state is computed
differently, once per run and up front, with the scalar code's own float comparisons:

- which command the 5 ms velocity loop holds at each loop (the latency deque of
  :class:`Powerbot` and its watchdog), as a place in a ring of the recent commands;
- the loops at which odometry is sampled (``_next_odom`` of :class:`Powerbot`), and the
  Gaussian noise of each sample (CPython's ``random.Random(seed).gauss`` sequence);
- the reference (:meth:`Trajectory.sample_array`, once per distinct trajectory).

Runs that share a time grid (start time, control period, velocity-loop period, number of
control steps) are simulated together; a batch may mix grids. A run that leaves
``dist_stop`` is simulated on like in the scalar loop and flagged ``diverged``; should a
state ever leave the reals (the limits and the torque saturation keep a valid
configuration finite), the scalar loop would raise ``NonFiniteInputError``, while here
that run's figures turn NaN and ``diverged`` is true, its neighbours untouched.

Chunks for a process pool or a cluster: :func:`split_chunks` and :func:`run_chunk` take
and return plain picklable values; a run's result does not depend on which other runs
share its chunk (every operation is element-wise), so any split gives the same bits.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple, Sequence

import numpy as np

from .closed_loop import control_steps
from .controllers import PARAMETERS, check_k2_direction
from .errors import ConfigError, DwmrError
from .geometry import apply_math, tracking_errors, unicycle_steps, wrap_angles
from .metrics import summarize
from .trajectories import sample_many

if TYPE_CHECKING:  # the run configuration; only its build(), duration, control_period, predict
    from .experiment import Experiment

SLACK = 1e-9       # s, the scalar loop's tolerance on time comparisons (plant.py)
BLOCK_TICKS = 200  # control instants whose state-independent inputs are prepared at once
TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class BatchResult:
    """The metrics of each run (the keys of ``Experiment.run().metrics``), in input order."""

    metrics: tuple[dict, ...]


def run_batch(experiments: Sequence[Experiment], *, block_ticks: int = BLOCK_TICKS) -> BatchResult:
    """Simulate every experiment; raises the error its ``build()`` or the scalar loop would
    raise for a bad configuration, prefixed with the run's index."""
    runs = [_prepare(index, exp) for index, exp in enumerate(experiments)]
    grids: dict[tuple, list[_Run]] = {}
    for run in runs:
        grids.setdefault(run.grid, []).append(run)
    metrics: list = [None] * len(runs)
    for grid, members in grids.items():
        for run, figures in zip(members, _Group(grid, members).simulate(block_ticks)):
            metrics[run.index] = figures
    return BatchResult(tuple(metrics))


def split_chunks(experiments: Sequence[Experiment],
                 size: int) -> tuple[tuple[Experiment, ...], ...]:
    """Consecutive chunks of at most ``size`` runs (hundreds make a task worth sending)."""
    if size < 1:
        raise ConfigError(f"chunk size must be >= 1, got {size}")
    items = tuple(experiments)
    return tuple(items[i:i + size] for i in range(0, len(items), size))


def run_chunk(chunk: Sequence[Experiment]) -> tuple[dict, ...]:
    """One task: a picklable sequence of experiments in, their metrics out (deterministic)."""
    return run_batch(chunk).metrics


# ------------------------------------------------------------------------- preparation

class _Run(NamedTuple):
    index: int
    grid: tuple            # (t0, control period, loop period, control steps)
    traj: object
    ctrl: object
    plant: object
    predict: bool


def _prepare(index: int, exp: Experiment) -> _Run:
    """The run's validated objects, from ``Experiment.build()`` like the scalar loop."""
    try:
        traj, ctrl, plant = exp.build()
        steps = control_steps(exp.duration, exp.control_period)
        if ctrl.k2_conflicts(traj.direction):   # run_closed_loop's Theorem 2 check
            check_k2_direction(ctrl.gains.k2, traj.direction, False)
    except DwmrError as err:
        raise type(err)(f"run {index}: {err}") from err
    grid = (plant.t, float(exp.control_period), plant.params.loop_period, steps)
    return _Run(index, grid, traj, ctrl, plant, bool(exp.predict))


def _trajectory_key(traj):
    """Equal analytic trajectories share one reference table; others are sampled alone."""
    try:
        return (traj.curve, traj.warp, traj.duration, traj.direction, traj.origin)
    except AttributeError:
        return id(traj)


def gauss_sequence(seed: int, count: int, *,
                   generator: np.random.Generator | None = None) -> np.ndarray:
    """The first ``count`` values ``z`` of ``random.Random(seed).gauss(0, 1)``, vectorised.

    CPython draws two uniforms per pair (Box-Muller): ``x = 2 pi u1``,
    ``g = sqrt(-2 log(1 - u2))``, then ``cos(x) g`` and ``sin(x) g``. numpy's MT19937, set
    to the state ``random.Random(seed)`` starts from, gives the same uniforms;
    ``math.log`` is applied element-wise (``np.log`` differs in the last bit here).
    ``generator``: an MT19937 ``Generator`` to reuse (its state is overwritten).
    """
    pairs = (count + 1) // 2
    state = random.Random(seed).getstate()[1]
    if generator is None:
        generator = np.random.Generator(np.random.MT19937(0))
    generator.bit_generator.state = {
        "bit_generator": "MT19937",
        "state": {"key": np.array(state[:624], dtype=np.uint32), "pos": state[624]}}
    u = generator.random(2 * pairs)
    x2pi = u[0::2] * TWO_PI
    g2rad = np.sqrt(-2.0 * apply_math(math.log, 1.0 - u[1::2]))
    z = np.empty(2 * pairs)
    z[0::2] = np.cos(x2pi) * g2rad
    z[1::2] = np.sin(x2pi) * g2rad
    return z[:count]


def odometry_states(times: np.ndarray, period: float) -> np.ndarray:
    """State indices (0 = the start) at which :class:`Powerbot` samples its odometry.

    ``times[i]`` is the plant's time after ``i`` loops. The scalar rule: after each loop,
    sample if ``t + 1e-9 >= next`` and then ``next += period`` (reset to ``t + period`` if
    still behind). The running ``next`` is a sequential sum (``np.add.accumulate``, the
    same additions); the exact loop below is the fallback when samples would collide
    (a period shorter than the loop, or a tie)."""
    thresholds = times[1:] + SLACK
    count = int((times[-1] - times[0]) / period) + 3
    nexts = np.full(count, period)
    nexts[0] = times[0] + period
    nexts = np.add.accumulate(nexts)
    states = np.searchsorted(thresholds, nexts, side="left") + 1
    states = states[states < len(times)]
    if np.all(np.diff(states) > 0):
        return np.concatenate(([0], states))
    out, nxt = [0], float(times[0]) + period
    for i in range(1, len(times)):
        t = float(times[i])
        if t + SLACK >= nxt:
            out.append(i)
            nxt += period
            if nxt < t + SLACK:
                nxt = t + period
    return np.array(out)


_DEFAULT_GAINS = {name: spec.default for name, spec in PARAMETERS.items()}


def _column(values, dtype=float) -> np.ndarray:
    return np.array(list(values), dtype=dtype)


# ------------------------------------------------------------------------- one time grid

class _Group:
    """Runs on one time grid: per-run constants, the precomputed schedules, the states."""

    def __init__(self, grid: tuple, runs: list[_Run]) -> None:
        t0, period, lp, steps = grid
        self.period, self.lp = period, lp
        # Runs ordered by control law, so each law works on a contiguous slice (a view).
        self.order = sorted(range(len(runs)), key=lambda i: _law_key(runs[i].ctrl))
        runs = [runs[i] for i in self.order]
        self.n = len(runs)
        self._constants(runs)
        self._segments = _segments([_law_key(r.ctrl) for r in runs])

        # Control instants t_k = t0 + k T (closed_loop.py), and the loops run by each
        # tick's advance(t_k + T) (Powerbot.advance): ends[k] loops done after tick k.
        self.t = t0 + np.arange(steps + 1) * period
        ends, loops = np.empty(steps + 1, dtype=np.int64), 0
        for k, t in enumerate(self.t.tolist()):
            t_end = t + period
            while t0 + (loops + 1) * lp <= t_end + SLACK:
                loops += 1
            ends[k] = loops
        self.ends = ends
        self.current = np.concatenate(([0], ends[:-1]))   # state index at each tick
        total = int(ends[-1])
        states_t = t0 + np.arange(total + 1) * lp           # Powerbot.t after i loops
        states_t[0] = t0
        self.states_t = states_t

        self._command_schedule(runs, states_t, total)
        self._odometry_schedule(runs, states_t)
        self._references(runs)

    # --- per-run constants ---------------------------------------------------------------
    def _constants(self, runs: list[_Run]) -> None:
        """Per-run constants: arrays ``(N,)``, or ``(2N,)`` for what the two channels of
        ``eta = (v, w)`` share (the v values of every run, then the w values; flat, since
        numpy's 2-D and broadcasting calls cost two to five flat ones). Products are formed
        as the scalar code forms them (``kd * n``, ``m * d * d``, ...), so the bits agree."""
        P = [r.plant.params for r in runs]
        U = [r.plant.uncertainty for r in runs]
        # A kind's gains record may hold only what it uses: the others take their
        # defaults (unused by that kind's law, but valid numbers for the arrays).
        G = [{**_DEFAULT_GAINS, **r.ctrl.p} for r in runs]
        bots = [r.plant for r in runs]
        lp = self.lp
        c = _column

        def pair(v, w, dtype=float):
            return np.concatenate((c(v, dtype), c(w, dtype)))

        # Velocity loop: PD (7) per channel, nominal inverse dynamics (5).
        self.kp = pair((p.kp_v for p in P), (p.kp_w for p in P))
        self.kdn = pair((p.kd_v * p.n_v for p in P), (p.kd_w * p.n_w for p in P))
        self.den = pair((1.0 + p.n_v * lp for p in P), (1.0 + p.n_w * lp for p in P))
        self.m_nom = c(p.mass for p in P)
        self.md_nom = c(p.mass * p.com_offset for p in P)
        self.i_nom = c(p.inertia + p.mass * p.com_offset * p.com_offset for p in P)
        self.half_r2 = pair((0.5 * p.wheel_radius for p in P), (0.5 * p.wheel_radius for p in P))
        self.radius = c(p.wheel_radius for p in P)
        self.lever = c(0.5 * p.track for p in P)
        self.plant_max = pair((p.v_max for p in P), (p.w_max for p in P))
        self.lp2 = np.full(2 * self.n, lp)
        # True model (2) with payload, and the uncertainties' derived constants.
        self.m_true = c(b.true_mass for b in bots)
        self.md_true = c(b.true_mass * b.true_com for b in bots)
        self.i_true = c(b.true_inertia + b.true_mass * b.true_com * b.true_com for b in bots)
        # The centripetal terms of (2), (5) vanish for every run with the centre of mass on
        # the axle (the default); they are then skipped (the same values).
        self.has_com = bool(np.any(self.md_nom != 0.0) or np.any(self.md_true != 0.0))
        self.tmax2 = pair((b.torque_limit for b in bots), (b.torque_limit for b in bots))
        self.neg_tmax2 = -self.tmax2
        self.tmax = self.tmax2[:self.n]
        self.lag2 = pair((b.lag_gain for b in bots), (b.lag_gain for b in bots))
        self.dist_f = c(u.disturbance_force for u in U)
        self.dist_m = c(u.disturbance_moment for u in U)
        self.dist_w = c(2.0 * math.pi * u.disturbance_freq for u in U)  # 2 pi f, as plant.py
        self.dist_sin = c((u.disturbance_freq > 0.0 for u in U), bool)
        self.has_dist = bool(np.any(self.dist_f != 0.0) or np.any(self.dist_m != 0.0))
        self.half_c2 = pair((0.5 * u.friction_coulomb for u in U),
                            (0.5 * u.friction_coulomb for u in U))
        self.half_b2 = pair((0.5 * u.friction_viscous for u in U),
                            (0.5 * u.friction_viscous for u in U))
        self.has_friction = bool(np.any(self.half_c2 > 0.0) or np.any(self.half_b2 > 0.0))
        # Pose lanes: lane 0 the true pose, lane 1 the odometry's when any run drifts (slip,
        # mis-calibration); each lane's twist is the wheels' times its factor.
        self.keep = c(b.slip_keep for b in bots)
        self.odom_gain = pair((b.odom_gain_v for b in bots), (b.odom_gain_w for b in bots))
        self.drifts = bool(np.any(self.keep != 1.0) or np.any(self.odom_gain != 1.0))
        q_xy, q_th = c(u.odom_quant_xy for u in U), c(u.odom_quant_theta for u in U)
        quantum = np.concatenate((q_xy, q_xy, q_th))
        self.quantised = quantum > 0.0
        self.quantum = np.where(self.quantised, quantum, 1.0)
        self.all_quantised = bool(np.all(self.quantised))
        self.predict = c((r.predict for r in runs), bool)
        self.start = np.array([tuple(b.pose) for b in bots], dtype=float).reshape(-1, 3)
        # Controller gains and limits (controllers.PARAMETERS), per run.
        self.k1, self.k3 = c(g["k1"] for g in G), c(g["k3"] for g in G)
        self.st_a = pair((g["a_v"] for g in G), (g["a_w"] for g in G))
        self.st_b = pair((g["b_v"] for g in G), (g["b_w"] for g in G))
        self.rho = pair((g["rho_v"] for g in G), (g["rho_w"] for g in G))
        self.eps = pair((g["eps_v"] for g in G), (g["eps_w"] for g in G))
        self.eps_zero = self.eps == 0.0                    # pure switching (eps = 0)
        self.any_eps_zero = bool(np.any(self.eps_zero))
        self.kx, self.ky = c(g["kx"] for g in G), c(g["ky"] for g in G)
        self.ktheta = c(g["ktheta"] for g in G)
        self.limit = pair((g["v_max"] for g in G), (g["w_max"] for g in G))
        self.neg_limit = -self.limit
        self.accel = pair((g["accel_v_max"] for g in G), (g["accel_w_max"] for g in G))
        self.k2_fixed = c(g["k2"] for g in G)
        self.k2_abs = np.abs(self.k2_fixed)
        self.k2_rule = c((g["k2_sign_rule"] for g in G), bool)
        self.init_ref2 = pair((g["integral_init"] == "reference" for g in G),
                              (g["integral_init"] == "reference" for g in G), bool)

    # --- schedules ---------------------------------------------------------------------
    def _command_schedule(self, runs: list[_Run], states_t: np.ndarray, total: int) -> None:
        """When each command reaches the velocity loop (:meth:`command_rows` uses it).

        Command k, issued at ``t_k``, is queued before tick k's loops and popped by the
        first loop ``j`` with ``T_j + 1e-9 >= t_k + latency`` (Powerbot._loop)."""
        latency = _column(r.plant.uncertainty.command_latency for r in runs)
        self.timeout = _column(r.plant.params.command_timeout for r in runs)
        arrival = self.t[:, None] + latency[None, :]
        popped = np.searchsorted(states_t[:total] + SLACK, arrival.ravel(), side="left")
        self.popped = np.maximum(popped.reshape(arrival.shape), self.current[:, None])
        # Loops from a tick's first loop to its command's popping (the longest; the
        # commands never popped excluded), and the ring of recent commands: a held command
        # k is followed by one not yet arrived, t_k+1 + latency > T_j > t_K - T_loop, so
        # it is at most (latency + T_loop) / T + 1 ticks old (checked per block).
        lead = np.where(self.popped < total, self.popped - self.current[:, None], 0)
        self.lead = int(lead.max(initial=0))
        self.command_ring = math.ceil((float(latency.max(initial=0.0)) + self.lp)
                                      / self.period) + 3
        slot = np.arange(len(self.t) + 2) % self.command_ring
        slot[0] = self.command_ring                        # row 0: the zero command
        self.command_offset = slot * (2 * self.n)          # history row -> ring offset
        # The watchdog: a held command older than command_timeout is a stop. The newest
        # popped command is younger than a period plus the latency (the next one is due),
        # so only a timeout below that (with a margin of 2) needs the exact check.
        self.watch = np.flatnonzero(self.timeout < 2.0 * (self.period + latency + self.lp))

    def command_rows(self, j0: int, j1: int, before: np.ndarray) -> np.ndarray:
        """``(j1 - j0, N)``: the row of the command history (k + 1 for command k, 0 for the
        zero command) that each loop ``j0 <= j < j1`` holds. ``before`` counts the commands
        popped before ``j0`` per run and is advanced to ``j1`` (blocks come in order)."""
        n = self.n
        first = int(np.searchsorted(self.current, j0 - self.lead, side="left"))
        last = int(np.searchsorted(self.current, j1, side="left"))
        popped = self.popped[first:last]
        here = (popped >= j0) & (popped < j1)
        lanes = np.broadcast_to(np.arange(n), popped.shape)
        counts = np.bincount(((popped - j0) * n + lanes)[here], minlength=(j1 - j0) * n)
        rows = np.cumsum(counts.reshape(j1 - j0, n), axis=0) + before
        before[:] = rows[-1] if len(rows) else before
        for i in self.watch:
            held = rows[:, i]
            issued = self.t[np.maximum(held - 1, 0)]
            stale = (held > 0) & (self.states_t[j0:j1] - issued > self.timeout[i])
            rows[:, i] = np.where(stale, 0, held)
        return rows

    def _odometry_schedule(self, runs: list[_Run], states_t: np.ndarray) -> None:
        """For each tick and run: the state index of the newest odometry sample, its
        ordinal (which noise values it carries), and the noise of every sample."""
        n = self.n
        ticks = len(self.t)
        sample_state = np.empty((ticks, n), dtype=np.int64)
        noise_index = np.empty((ticks, n), dtype=np.int64)
        noise, offset = [], 0
        generator = np.random.Generator(np.random.MT19937(0))  # state set per run's seed
        for i, r in enumerate(runs):
            u = r.plant.uncertainty
            states = odometry_states(states_t, u.odom_period)
            ordinal = np.searchsorted(states, self.current, side="right") - 1
            sample_state[:, i] = states[ordinal]
            noise_index[:, i] = offset + ordinal
            noise.append(_odometry_noise(u, len(states), generator))
            offset += len(states)
        self.sample_state = sample_state
        self.noise_index = noise_index
        noise = np.concatenate(noise, axis=1) if noise else np.zeros((3, 0))
        self.has_noise = bool(np.any(noise != 0.0))
        self.noise = noise.ravel()                        # x of every sample, then y, theta
        self.noise_channel = np.arange(3) * noise.shape[1]
        self.ring = int(max(2, np.max(self.current[:, None] - sample_state) + 1))
        # State index -> offset of its slot in the ring; the lanes of the 5 channels.
        self.ring_offset = np.arange(len(states_t)) % self.ring * (5 * n)
        self.lanes5 = np.arange(5 * n).reshape(5, n)
        self.lanes2 = np.arange(2 * n).reshape(2, n)

    def _references(self, runs: list[_Run]) -> None:
        """Reference table ``(ticks, distinct trajectories, 5)``: x, y, theta, v, w."""
        keys, tables, which = {}, [], []
        for r in runs:
            key = _trajectory_key(r.traj)
            if key not in keys:
                keys[key] = len(tables)
                sample = getattr(r.traj, "sample_array", None)
                table = sample(self.t) if sample else sample_many(r.traj, self.t)
                tables.append(table[:, 1:6])
            which.append(keys[key])
        self.ref = np.stack(tables, axis=1)
        self.ref_of = np.array(which)

    # --- simulation --------------------------------------------------------------------
    def simulate(self, block_ticks: int) -> list[dict]:
        """Run every tick and loop; the metrics of each run, in the group's input order."""
        ticks = len(self.t)
        s = _State(self)
        popped_before = np.zeros(self.n, dtype=np.int64)
        with np.errstate(all="ignore"):  # a diverging run goes to inf/NaN; it is flagged
            for k0 in range(0, ticks, block_ticks):
                k1 = min(ticks, k0 + block_ticks)
                block = _Block(self, k0, k1, popped_before)
                for k in range(k0, k1):
                    s.tick(self, block, k)
                    for j in range(int(self.current[k]), int(self.ends[k])):
                        s.loop(self, block, j)
        # The metrics of each run (closed_loop.run_closed_loop), from the columns of the
        # histories (ticks, N) as the scalar loop passes the columns of its rows.
        n = self.n
        err = s.hist_err
        e = np.hypot(err[:, :n], err[:, n:2 * n])
        rel_t = self.t - self.t[0]
        out: list = [None] * n
        for i in range(n):
            figures = summarize(rel_t, np.ascontiguousarray(e[:, i]), err[:, 2 * n + i],
                                s.hist_c[:, i], s.hist_c[:, n + i])
            figures["torque_saturated_s"] = int(s.saturated[i]) * self.lp
            out[self.order[i]] = figures
        return out


def _law_key(ctrl) -> tuple:
    """(order, kind, feed-forward): each kind's feed-forward option by its own name."""
    p = ctrl.p
    if ctrl.kind == "stsmc":
        return (0, ctrl.kind, p["feedforward"])
    if ctrl.kind == "fosmc_bl":
        return (1, ctrl.kind, p["feedforward_bl"])
    return (2, ctrl.kind, p["feedforward_kanayama"])


def _segments(keys: list[tuple]) -> list[tuple[str, bool, slice]]:
    """Contiguous slices of equal control law: ``(kind, reference feed-forward, slice)``."""
    out, start = [], 0
    for i in range(1, len(keys) + 1):
        if i == len(keys) or keys[i] != keys[start]:
            out.append((keys[start][1], keys[start][2] == "reference", slice(start, i)))
            start = i
    return out


def _odometry_noise(u, samples: int, generator: np.random.Generator) -> np.ndarray:
    """``(3, samples)``: the noise added to x, y, theta of each odometry sample, drawn in
    Powerbot._measure's order (x, y if ``odom_noise_xy``, then theta if ``odom_noise_theta``)
    as ``gauss(0, sigma) = 0 + z sigma``; zeros where a noise is off."""
    out = np.zeros((3, samples))
    per = 2 * (u.odom_noise_xy > 0.0) + (u.odom_noise_theta > 0.0)
    if per:
        z = gauss_sequence(u.seed, per * samples, generator=generator).reshape(samples, per)
        if u.odom_noise_xy > 0.0:
            out[0] = 0.0 + z[:, 0] * u.odom_noise_xy
            out[1] = 0.0 + z[:, 1] * u.odom_noise_xy
        if u.odom_noise_theta > 0.0:
            out[2] = 0.0 + z[:, per - 1] * u.odom_noise_theta
    return out


class _Block:
    """State-independent inputs of ticks ``k0 <= k < k1`` and of their loops, per run."""

    def __init__(self, g: _Group, k0: int, k1: int, popped_before: np.ndarray) -> None:
        n = g.n
        self.k0 = k0
        ref = g.ref[k0:k1][:, g.ref_of]                              # (ticks, N, 5)
        self.x_r, self.y_r, self.theta_r = ref[:, :, 0], ref[:, :, 1], ref[:, :, 2]
        self.eta_r = np.concatenate((ref[:, :, 3], ref[:, :, 4]), axis=1)   # (ticks, 2N)
        # Theorem 2's sign rule (Controller.k2_for): k2 takes the sign of v_r.
        signed = np.where(ref[:, :, 3] < 0.0, -g.k2_abs, g.k2_abs)
        self.k2 = np.where(g.k2_rule, signed, g.k2_fixed)
        # The newest odometry sample: its place in the ring (x, y, theta, v, w), its stamp.
        state = g.sample_state[k0:k1]
        ticks = k1 - k0
        self.odom_flat = (g.ring_offset[state][:, None, :] + g.lanes5[None]).reshape(ticks, 5 * n)
        self.odom_t = g.states_t[state]
        if g.has_noise:                                           # (ticks, 3N): x, y, theta
            where = g.noise_index[k0:k1][:, None, :] + g.noise_channel[None, :, None]
            self.noise = g.noise.take(where.reshape(ticks, 3 * n))
        # Loops of these ticks: the command each one holds, as its place in the ring of
        # recent commands (the last slot: the zero command); the disturbance.
        self.j0 = j0 = int(g.current[k0])
        j1 = int(g.ends[k1 - 1])
        rows = g.command_rows(j0, j1, popped_before)
        tick_of_loop = np.searchsorted(g.ends, np.arange(j0, j1), side="right")
        if np.any((rows > 0) & (tick_of_loop[:, None] + 1 - rows >= g.command_ring)):
            raise AssertionError("batch: a held command left the ring")  # pragma: no cover
        offset = g.command_offset[rows]                       # (loops, N)
        self.uniform = (np.all(offset == offset[:, :1], axis=1) if n else
                        np.ones(len(rows), bool)).tolist()
        self.uniform_slot = (offset[:, 0] // (2 * n)).tolist() if n else [0] * len(rows)
        self.command_flat = (offset[:, None, :] + g.lanes2[None, :, :]).reshape(len(rows), 2 * n)
        if g.has_dist:
            # Powerbot._loop: scale 1 (constant) or sin(2 pi f t); F scale and M scale.
            scale = np.where(g.dist_sin, np.sin(g.dist_w * g.states_t[j0:j0 + len(rows), None]),
                             1.0)
            self.force_d = g.dist_f * scale
            self.minus_force_d = -self.force_d
            self.moment_d = g.dist_m * scale


class _State:
    """The runs' states, their command history and what the metrics need."""

    def __init__(self, g: _Group) -> None:
        n, ticks = g.n, len(g.t)
        lanes = 2 if g.drifts else 1
        # Plant (Powerbot): eta = (v, w), wheel torques (tau_r, tau_l), the PD's filter
        # states, each (2N,); the pose lanes x, y, theta, each (lanes N,).
        self.eta, self.tau = np.zeros(2 * n), np.zeros(2 * n)
        self.pd_d, self.pd_last = np.zeros(2 * n), np.zeros(2 * n)
        # Loop temporaries.
        self.scratch, self.tau_c = np.empty(2 * n), np.empty(2 * n)
        self.v_lane, self.w_lane = np.empty(lanes * n), np.empty(lanes * n)
        self.x, self.y, self.theta = (np.tile(g.start[:, c], lanes) for c in range(3))
        self.saturated = np.zeros(n, dtype=np.int64)
        # Ring of the odometry's view of the last states (its pose, the wheels' twist), so
        # a tick reads the sample its odometry took some loops before.
        self.ring = np.zeros((g.ring, 5 * n))
        self._store(0)
        # The recent commands (command k in slot (k + 1) % ring, clipped to the plant's
        # limits as Powerbot._loop does; the last slot the zero command), the controller's
        # outputs and the true pose's tracking error (10) at each control instant.
        self.cmd = np.zeros((g.command_ring + 1, 2 * n))
        self.hist_c = np.empty((ticks, 2 * n))
        self.hist_err = np.empty((ticks, 3 * n))
        # Controller: STSMC integral terms (v_2, w_2), the previous command.
        self.integral = np.zeros(2 * n)
        self.prev = None
        self.t_prev = 0.0

    def _store(self, i: int) -> None:
        n = len(self.eta) // 2
        slot = self.ring[i % len(self.ring)]
        slot[:n], slot[n:2 * n], slot[2 * n:3 * n] = self.x[-n:], self.y[-n:], self.theta[-n:]
        slot[3 * n:] = self.eta

    # --- one control instant (closed_loop.run_closed_loop, control_step) ----------------
    def tick(self, g: _Group, b: _Block, k: int) -> None:
        kb = k - b.k0
        t = float(g.t[k])
        n = g.n
        # The newest odometry sample (Powerbot._measure): noise, quantisation, wrap, and
        # the encoders' twist through the odometry's calibration.
        sample = self.ring.take(b.odom_flat[kb])
        pose = sample[:3 * n]
        if g.has_noise:
            pose += b.noise[kb]
        quantised = np.rint(pose / g.quantum) * g.quantum
        pose = quantised if g.all_quantised else np.where(g.quantised, quantised, pose)
        x, y, theta = pose[:n], pose[n:2 * n], wrap_angles(pose[2 * n:])
        twist = g.odom_gain * sample[3 * n:] if g.drifts else sample[3 * n:]
        # predict_pose: from the sample's stamp to t with its own twist (1), if later.
        dt_odom = t - b.odom_t[kb]
        ahead = g.predict & (dt_odom > 0.0)
        if ahead.any():
            px, py, ptheta = unicycle_steps(x, y, theta, twist[:n], twist[n:], dt_odom)
            x, y, theta = (np.where(ahead, px, x), np.where(ahead, py, y),
                           np.where(ahead, ptheta, theta))
        # Tracking error (10) against the reference at t.
        x_e, y_e, theta_e = tracking_errors(x, y, theta, b.x_r[kb], b.y_r[kb], b.theta_r[kb])
        # Command box (Controller.rate_box): within accel dt of the previous command; the
        # first tick (dt = 0) ramps from the odometry's twist over one period.
        if self.prev is None:
            self.prev, dt = twist, 0.0
        else:
            dt = t - self.t_prev
        self.t_prev = t
        lo, hi = _window(self.prev, g.limit, g.neg_limit, g.accel, dt if dt > 0.0 else g.period)
        # Sliding surfaces (12), then each segment's law on its slice of runs.
        sigma = np.empty(2 * n)
        np.multiply(g.k1, x_e, out=sigma[:n])
        sigma[n:] = b.k2[kb] * y_e + g.k3 * np.sin(0.5 * theta_e)
        raw = np.empty(2 * n)
        eta_r = b.eta_r[kb]
        pair = _pairs(n)
        for kind, feedforward, sl in g._segments:
            if kind == "stsmc":
                pair(raw, sl)[:] = self._stsmc(g, sl, pair, feedforward, k == 0, dt,
                                               theta_e[sl], pair(eta_r, sl), pair(sigma, sl),
                                               pair(lo, sl), pair(hi, sl))
            elif kind == "fosmc_bl":
                # FOSMC with boundary layer (27): rho sigma / (|sigma| + eps); eps = 0 is
                # rho sign(sigma) (controllers.boundary_layer); the feed-forward first.
                sig, rho = pair(sigma, sl), pair(g.rho, sl)
                law = rho * sig / (np.abs(sig) + pair(g.eps, sl))
                if g.any_eps_zero:
                    law = np.where(pair(g.eps_zero, sl), rho * np.sign(sig), law)
                if feedforward:
                    ff = eta_r.copy()
                    ff.reshape(2, -1)[0] *= np.cos(theta_e)
                    law = pair(ff, sl) + law
                pair(raw, sl)[:] = law
            else:
                # Kanayama et al. 1990 (controllers.kanayama_law), with or without its
                # reference terms.
                v_r, w_r, te = eta_r[:n][sl], eta_r[n:][sl], theta_e[sl]
                if feedforward:
                    raw[:n][sl] = v_r * np.cos(te) + g.kx[sl] * x_e[sl]
                    raw[n:][sl] = (w_r + v_r * g.ky[sl] * y_e[sl]
                                   + np.abs(v_r) * g.ktheta[sl] * np.sin(te))
                else:
                    raw[:n][sl] = g.kx[sl] * x_e[sl]
                    raw[n:][sl] = (v_r * g.ky[sl] * y_e[sl]
                                   + np.abs(v_r) * g.ktheta[sl] * np.sin(te))
        out = np.maximum(lo, np.minimum(hi, raw))
        self.prev = out
        self.hist_c[k] = out
        # Powerbot.command; the velocity loop clips to the plant's limits (done here once).
        self.cmd[(k + 1) % g.command_ring] = np.maximum(-g.plant_max, np.minimum(g.plant_max, out))
        # The true pose's error, for the metrics.
        errors = self.hist_err[k]
        errors[:n], errors[n:2 * n], errors[2 * n:] = tracking_errors(
            self.x[:n], self.y[:n], self.theta[:n], b.x_r[kb], b.y_r[kb], b.theta_r[kb])

    def _stsmc(self, g: _Group, sl: slice, pair, feedforward: bool, first: bool, dt: float,
               theta_e, eta_r, sigma, lo, hi) -> np.ndarray:
        """Super-twisting (25) for both channels (rows v, w) of one slice: ``eta_c = ff +
        a |sigma|^(1/2) sign(sigma) + (v_2, w_2)``, then the anti-wind-up Euler step of the
        integral terms (controllers.Stsmc._law, _integrate)."""
        limit = pair(g.limit, sl)
        integral = pair(self.integral, sl)         # a view: updated in place below
        if feedforward:
            ff = eta_r.copy()                      # (v_r cos theta_e, w_r)
            ff.reshape(2, -1)[0] *= np.cos(theta_e)
        else:
            ff = 0.0
        if first:
            integral[:] = np.where(pair(g.init_ref2, sl), _clip(eta_r - ff, limit), integral)
        sgn = np.sign(sigma)
        raw = ff + pair(g.st_a, sl) * np.sqrt(np.abs(sigma)) * sgn + integral
        rate = pair(g.st_b, sl) * sgn
        frozen = ((raw >= hi) & (rate > 0.0)) | ((raw <= lo) & (rate < 0.0))
        integral[:] = np.where(frozen, integral, _clip(integral + rate * dt, limit))
        return raw

    # --- one 5 ms velocity loop (Powerbot._loop) ----------------------------------------
    def loop(self, g: _Group, b: _Block, j: int) -> None:
        """One loop. Arrays of both channels are flat ``(2N,)``; ``out=`` where a line would
        allocate; the scalar code's operations in its order (products commuted aside)."""
        jb = j - b.j0
        n = g.n
        eta_c = self.cmd[b.uniform_slot[jb]] if b.uniform[jb] else self.cmd.take(b.command_flat[jb])
        eta = self.eta
        v, w = eta[:n], eta[n:]
        # PD with filtered derivative (7) on eta_c - eta, backward Euler (plant._PD):
        # d = (d + kd N (err - last)) / (1 + N T), u = kp err + d.
        err = eta_c - eta
        d, scratch = self.pd_d, self.scratch
        np.subtract(err, self.pd_last, out=scratch)
        scratch *= g.kdn
        d += scratch
        d /= g.den
        self.pd_last = err
        u = np.multiply(g.kp, err, out=scratch)
        u += d
        # Nominal inverse dynamics (5), tau = B^-1 (C eta + M u): with the moment arm
        # turn = moment / L, (tau_r, tau_l) = (r/2) (force + turn, force - turn).
        force = g.m_nom * u[:n]
        moment = g.i_nom * u[n:]
        if g.has_com:
            force = force - g.md_nom * w * w
            moment = moment + g.md_nom * w * v
        tau = self.tau_c
        np.divide(moment, g.lever, out=moment)
        np.add(force, moment, out=tau[:n])
        np.subtract(force, moment, out=tau[n:])
        tau *= g.half_r2
        # Torque limit (less the battery sag), counted; then the actuator lag.
        magnitude = np.abs(tau, out=scratch)
        self.saturated += np.maximum(magnitude[:n], magnitude[n:]) > g.tmax
        np.minimum(tau, g.tmax2, out=tau)
        np.maximum(tau, g.neg_tmax2, out=tau)
        tau -= self.tau
        tau *= g.lag2
        self.tau += tau
        # psi (3): the disturbance opposing motion along x and about z, wheel friction.
        force_d = moment_d = 0.0
        if g.has_dist:
            force_d = np.where(v >= 0.0, b.force_d[jb], b.minus_force_d[jb])
            moment_d = b.moment_d[jb]
        if g.has_friction:
            # The wheels' surface speeds v +- L w, plant.wheel_friction.
            speed = self.tau_c
            turn = g.lever * w
            np.add(v, turn, out=speed[:n])
            np.subtract(v, turn, out=speed[n:])
            f = g.half_c2 * np.sign(speed)
            f += g.half_b2 * speed
            f_r, f_l = f[:n], f[n:]
            force_d = force_d + (f_r + f_l)
            moment_d = moment_d + g.lever * (f_r - f_l)
        # Dynamics (2) solved for eta' (plant.forward_dynamics); Euler step.
        tau_r, tau_l = self.tau[:n], self.tau[n:]
        force = (tau_r + tau_l) / g.radius
        moment = g.lever * (tau_r - tau_l) / g.radius
        if g.has_com:
            force = force + g.md_true * w * w
            moment = moment - g.md_true * w * v
        if g.has_dist or g.has_friction:
            force = force - force_d
            moment = moment - moment_d
        accel = scratch
        np.divide(force, g.m_true, out=accel[:n])
        np.divide(moment, g.i_true, out=accel[n:])
        accel *= g.lp2
        self.eta = eta + accel
        # Kinematics (1) over the loop at the mean twist, for each pose lane.
        mid = np.add(eta, self.eta, out=accel)
        mid *= 0.5
        if g.drifts:
            v_lane, w_lane = self.v_lane, self.w_lane
            np.multiply(g.keep, mid[:n], out=v_lane[:n])          # true: (1 - slip) eta
            np.multiply(g.keep, mid[n:], out=w_lane[:n])
            np.multiply(g.odom_gain[:n], mid[:n], out=v_lane[n:])  # odometry's calibration
            np.multiply(g.odom_gain[n:], mid[n:], out=w_lane[n:])
        else:
            v_lane, w_lane = mid[:n], mid[n:]
        self.x, self.y, self.theta = unicycle_steps(self.x, self.y, self.theta,
                                                    v_lane, w_lane, g.lp)
        self._store(j + 1)


def _pairs(n: int):
    """``pair(a, sl)``: the v and w values of a flat ``(2N,)`` array for the runs ``sl``:
    the flat array itself when ``sl`` spans every run (one-dimensional numpy calls are
    the cheapest), else its ``(2, len(sl))`` view."""
    def pair(a, sl):
        return a if sl.stop - sl.start == n else a.reshape(2, n)[:, sl]
    return pair


def _clip(value, limit):
    """controllers._clip: ``max(-limit, min(limit, value))``."""
    return np.maximum(-limit, np.minimum(limit, value))


def _window(prev, limit, neg_limit, accel, dt):
    """controllers._window: ``[-limit, limit]`` intersected with ``prev +- accel dt``."""
    prev = np.maximum(neg_limit, np.minimum(limit, prev))
    step = accel * dt
    return np.maximum(neg_limit, prev - step), np.minimum(limit, prev + step)


__all__ = ["BatchResult", "gauss_sequence", "odometry_states", "run_batch", "run_chunk",
           "split_chunks"]
