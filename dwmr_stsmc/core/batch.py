"""Many closed loops at once: :func:`run_closed_loop` vectorised over runs with numpy.

Each of N runs has its own plant parameters, uncertainties (odometry period, latency,
lag, noise seed, friction, ...), controller kind and gains, and trajectory; every state
is an array of shape ``(N,)``. The discretisation is the scalar loop's, operation for
operation and in the same order (``closed_loop.py``, ``plant.py``, ``controllers.py``), so
each run's states, and so its metrics, are bit for bit the scalar core's
(``test/test_core_batch.py``). Only what does not depend on the state is computed
differently, once per run and up front, with the scalar code's own float comparisons:

- which command the 5 ms velocity loop holds at each loop (the latency deque of
  :class:`Powerbot` and its watchdog), as a row of the command history per loop;
- the loops at which odometry is sampled (``_next_odom`` of :class:`Powerbot`), and the
  Gaussian noise of each sample (CPython's ``random.Random(seed).gauss`` sequence);
- the reference (:meth:`Trajectory.sample_array`, once per distinct trajectory).

Runs that share a time grid (start time, control period, velocity-loop period, number of
control steps) are simulated together; a batch may mix grids. A run whose state leaves
the reals is not an error here (the scalar loop raises ``NonFiniteInputError``): its
metrics are NaN and ``diverged`` is true, like a run that leaves ``dist_stop``.

Chunks for a process pool or a cluster: :func:`split_chunks` and :func:`run_chunk` take
and return plain picklable values; a run's result does not depend on which other runs
share its chunk (every operation is element-wise), so any split gives the same bits.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np

from .closed_loop import Experiment, control_steps
from .controllers import check_k2_direction
from .errors import DwmrError
from .geometry import apply_math, tracking_errors, unicycle_steps, wrap_angles
from .metrics import summarize
from .trajectories import sample_many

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


def split_chunks(experiments: Sequence[Experiment], size: int) -> tuple[tuple[Experiment, ...], ...]:
    """Consecutive chunks of at most ``size`` runs (hundreds make a task worth sending)."""
    if size < 1:
        raise ValueError(f"chunk size must be >= 1, got {size}")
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
        steps = control_steps(exp.duration, exp.period)
        check_k2_direction(ctrl.p["k2"], traj.direction, ctrl.p["k2_sign_rule"])
    except DwmrError as err:
        raise type(err)(f"run {index}: {err}") from err
    grid = (plant.t, float(exp.period), plant.params.loop_period, steps)
    return _Run(index, grid, traj, ctrl, plant, bool(exp.predict))


def _trajectory_key(traj):
    """Equal analytic trajectories share one reference table; others are sampled alone."""
    try:
        return (traj.curve, traj.warp, traj.duration, traj.direction, traj.origin)
    except AttributeError:
        return id(traj)


def gauss_sequence(seed: int, count: int) -> np.ndarray:
    """The first ``count`` values ``z`` of ``random.Random(seed).gauss(0, 1)``, vectorised.

    CPython draws two uniforms per pair (Box-Muller): ``x = 2 pi u1``,
    ``g = sqrt(-2 log(1 - u2))``, then ``cos(x) g`` and ``sin(x) g``. numpy's MT19937, set
    to the state ``random.Random(seed)`` starts from, gives the same uniforms;
    ``math.log`` is applied element-wise (``np.log`` differs in the last bit here).
    """
    pairs = (count + 1) // 2
    state = random.Random(seed).getstate()[1]
    bits = np.random.MT19937()
    bits.state = {"bit_generator": "MT19937",
                  "state": {"key": np.array(state[:624], dtype=np.uint32), "pos": state[624]}}
    u = np.random.Generator(bits).random(2 * pairs)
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
        self.n = n = len(runs)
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

    # --- per-run constants -------------------------------------------------------------
    def _constants(self, runs: list[_Run]) -> None:
        P = [r.plant.params for r in runs]
        U = [r.plant.uncertainty for r in runs]
        G = [r.ctrl.p for r in runs]
        bots = [r.plant for r in runs]
        lp = self.lp
        c = _column
        # Velocity loop: PD (7) per channel, nominal inverse dynamics (5).
        self.kp_v, self.kp_w = c(p.kp_v for p in P), c(p.kp_w for p in P)
        self.kdn_v = c(p.kd_v * p.n_v for p in P)          # kd N, as _PD evaluates it
        self.kdn_w = c(p.kd_w * p.n_w for p in P)
        self.den_v = c(1.0 + p.n_v * lp for p in P)        # 1 + N T
        self.den_w = c(1.0 + p.n_w * lp for p in P)
        self.m_nom = c(p.mass for p in P)
        self.md_nom = c(p.mass * p.com_offset for p in P)
        self.i_nom = c(p.inertia + p.mass * p.com_offset * p.com_offset for p in P)
        self.half_r = c(0.5 * p.wheel_radius for p in P)
        self.radius = c(p.wheel_radius for p in P)
        self.lever = c(0.5 * p.track for p in P)
        self.plant_v_max, self.plant_w_max = c(p.v_max for p in P), c(p.w_max for p in P)
        # True model (2) with payload, and the uncertainties' derived constants.
        self.m_true = c(b.true_mass for b in bots)
        self.md_true = c(b.true_mass * b.true_com for b in bots)
        self.i_true = c(b.true_inertia + b.true_mass * b.true_com * b.true_com for b in bots)
        self.has_com = bool(np.any(self.md_nom != 0.0) or np.any(self.md_true != 0.0))
        self.tmax = c(b.torque_limit for b in bots)
        self.lag = c(b.lag_gain for b in bots)
        self.dist_f = c(u.disturbance_force for u in U)
        self.dist_m = c(u.disturbance_moment for u in U)
        self.dist_w = c(2.0 * math.pi * u.disturbance_freq for u in U)  # 2 pi f, as plant.py
        self.dist_sin = c((u.disturbance_freq > 0.0 for u in U), bool)
        self.has_dist = bool(np.any(self.dist_f != 0.0) or np.any(self.dist_m != 0.0))
        self.half_c = c(0.5 * u.friction_coulomb for u in U)
        self.half_b = c(0.5 * u.friction_viscous for u in U)
        self.has_friction = bool(np.any(self.half_c > 0.0) or np.any(self.half_b > 0.0))
        self.keep = c(b.slip_keep for b in bots)
        self.gain_v, self.gain_w = c(b.odom_gain_v for b in bots), c(b.odom_gain_w for b in bots)
        self.drifts = bool(np.any(self.keep != 1.0) or np.any(self.gain_v != 1.0)
                           or np.any(self.gain_w != 1.0))
        self.q_xy, self.q_th = c(u.odom_quant_xy for u in U), c(u.odom_quant_theta for u in U)
        self.predict = c((r.predict for r in runs), bool)
        self.start = np.array([tuple(b.pose) for b in bots], dtype=float).reshape(-1, 3)
        # Controller gains and limits (controllers.PARAMETERS), per run.
        for name in ("k1", "k3", "a_v", "b_v", "a_w", "b_w", "rho_v", "rho_w", "eps_v", "eps_w",
                     "kx", "ky", "ktheta", "v_max", "w_max", "accel_v_max", "accel_w_max"):
            setattr(self, "g_" + name, c(g[name] for g in G))
        self.k2_fixed = c(g["k2"] for g in G)
        self.k2_abs = np.abs(self.k2_fixed)
        self.k2_rule = c((g["k2_sign_rule"] for g in G), bool)
        self.init_ref = c((g["integral_init"] == "reference" for g in G), bool)

    # --- schedules ---------------------------------------------------------------------
    def _command_schedule(self, runs: list[_Run], states_t: np.ndarray, total: int) -> None:
        """Row of the command history each loop holds (0: the zero command).

        Command k, issued at ``t_k``, is queued before tick k's loops and popped by the
        first loop ``j`` with ``T_j + 1e-9 >= t_k + latency`` (Powerbot._loop); a loop
        holds the newest popped command unless ``T_j - t_k > command_timeout``."""
        n = self.n
        latency = _column(r.plant.uncertainty.command_latency for r in runs)
        timeout = _column(r.plant.params.command_timeout for r in runs)
        arrival = self.t[:, None] + latency[None, :]
        popped = np.searchsorted(states_t[:total] + SLACK, arrival.ravel(), side="left")
        popped = np.maximum(popped.reshape(arrival.shape), self.current[:, None])
        loops = np.arange(total)
        rows = np.empty((total, n), dtype=np.int32)
        for i in range(n):
            held = np.searchsorted(popped[:, i], loops, side="right") - 1
            stale = (held < 0) | (states_t[:total] - self.t[np.maximum(held, 0)] > timeout[i])
            rows[:, i] = np.where(stale, 0, held + 1)
        self.command_rows = rows

    def _odometry_schedule(self, runs: list[_Run], states_t: np.ndarray) -> None:
        """For each tick and run: the state index of the newest odometry sample, its
        ordinal (which noise values it carries), and the noise of every sample."""
        n = self.n
        ticks = len(self.t)
        sample_state = np.empty((ticks, n), dtype=np.int64)
        noise_index = np.empty((ticks, n), dtype=np.int64)
        noise, offset = [], 0
        for i, r in enumerate(runs):
            u = r.plant.uncertainty
            states = odometry_states(states_t, u.odom_period)
            ordinal = np.searchsorted(states, self.current, side="right") - 1
            sample_state[:, i] = states[ordinal]
            noise_index[:, i] = offset + ordinal
            noise.append(_odometry_noise(u, len(states)))
            offset += len(states)
        self.sample_state = sample_state
        self.noise_index = noise_index
        self.noise = np.concatenate(noise, axis=1) if noise else np.zeros((3, 0))
        self.has_noise = bool(np.any(self.noise != 0.0))
        self.ring = int(max(2, np.max(self.current[:, None] - sample_state) + 1))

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
        n, ticks = self.n, len(self.t)
        s = _State(self)
        with np.errstate(all="ignore"):  # a diverging run goes to inf/NaN; it is flagged
            for k0 in range(0, ticks, block_ticks):
                k1 = min(ticks, k0 + block_ticks)
                block = _Block(self, s, k0, k1)
                for k in range(k0, k1):
                    s.tick(self, block, k)
                    j0 = int(self.current[k])
                    for j in range(j0, int(self.ends[k])):
                        s.loop(self, block, j)
            x_e, y_e, theta_e = tracking_errors(s.hist_x, s.hist_y, s.hist_theta,
                                                *(self.ref[:, self.ref_of, c] for c in range(3)))
        e = np.hypot(x_e, y_e)
        rel_t = self.t - self.t[0]
        out = [None] * n
        for i in range(n):
            figures = summarize(rel_t, e[:, i], theta_e[:, i], s.hist_v_c[:, i], s.hist_w_c[:, i])
            figures["torque_saturated_s"] = int(s.saturated[i]) * self.lp
            out[self.order[i]] = figures
        return out


def _law_key(ctrl) -> tuple:
    if ctrl.kind == "stsmc":
        return (0, ctrl.kind, ctrl.p["feedforward"])
    return (1 if ctrl.kind == "fosmc_bl" else 2, ctrl.kind, "")


def _segments(keys: list[tuple]) -> list[tuple[str, bool, slice]]:
    """Contiguous slices of equal control law: ``(kind, reference feed-forward, slice)``."""
    out, start = [], 0
    for i in range(1, len(keys) + 1):
        if i == len(keys) or keys[i] != keys[start]:
            out.append((keys[start][1], keys[start][2] == "reference", slice(start, i)))
            start = i
    return out


def _odometry_noise(u, samples: int) -> np.ndarray:
    """``(3, samples)``: the noise added to x, y, theta of each odometry sample, drawn in
    Powerbot._measure's order (x, y if ``odom_noise_xy``, then theta if ``odom_noise_theta``)
    as ``gauss(0, sigma) = 0 + z sigma``; zeros where a noise is off."""
    out = np.zeros((3, samples))
    per = 2 * (u.odom_noise_xy > 0.0) + (u.odom_noise_theta > 0.0)
    if per:
        z = gauss_sequence(u.seed, per * samples).reshape(samples, per)
        if u.odom_noise_xy > 0.0:
            out[0] = 0.0 + z[:, 0] * u.odom_noise_xy
            out[1] = 0.0 + z[:, 1] * u.odom_noise_xy
        if u.odom_noise_theta > 0.0:
            out[2] = 0.0 + z[:, per - 1] * u.odom_noise_theta
    return out


class _Block:
    """State-independent inputs of ticks ``k0 <= k < k1`` and of their loops, per run."""

    def __init__(self, g: _Group, s: "_State", k0: int, k1: int) -> None:
        n = g.n
        self.k0 = k0
        lanes = np.arange(n)
        ref = g.ref[k0:k1][:, g.ref_of]                  # (ticks, n, 5)
        self.x_r, self.y_r, self.theta_r, self.v_r, self.w_r = (ref[:, :, c] for c in range(5))
        # Theorem 2's sign rule (Controller.k2_for): k2 takes the sign of v_r.
        signed = np.where(self.v_r < 0.0, -g.k2_abs, g.k2_abs)
        self.k2 = np.where(g.k2_rule, signed, g.k2_fixed)
        state = g.sample_state[k0:k1]
        self.odom_flat = (state % g.ring) * n + lanes
        self.odom_t = g.states_t[state]
        if g.has_noise:
            self.noise_x, self.noise_y, self.noise_theta = (g.noise[c][g.noise_index[k0:k1]]
                                                            for c in range(3))
        # Loops of these ticks: the command row each one holds, the disturbance scale.
        self.j0 = j0 = int(g.current[k0])
        j1 = int(g.ends[k1 - 1])
        rows = g.command_rows[j0:j1]
        self.uniform = np.all(rows == rows[:, :1], axis=1) if rows.size else np.zeros(0, bool)
        self.uniform_row = rows[:, 0] if rows.size else rows
        self.command_flat = rows.astype(np.intp) * n + lanes
        if g.has_dist:
            # Powerbot._loop: scale = 1 (constant) or sin(2 pi f t); F scale and M scale.
            t = g.states_t[j0:j1, None]
            scale = np.where(g.dist_sin, np.sin(g.dist_w * t), 1.0)
            self.force_d = g.dist_f * scale
            self.moment_d = g.dist_m * scale


class _State:
    """The runs' states, command history and metric histories."""

    def __init__(self, g: _Group) -> None:
        n, ticks = g.n, len(g.t)
        zeros = lambda: np.zeros(n)  # noqa: E731
        # Plant (Powerbot): velocities, torques, the PD's filter states, pose(s).
        self.v, self.w = zeros(), zeros()
        self.tau_r, self.tau_l = zeros(), zeros()
        self.d_v, self.d_w, self.last_v, self.last_w = zeros(), zeros(), zeros(), zeros()
        self.x, self.y, self.theta = (g.start[:, c].copy() for c in range(3))
        self.saturated = np.zeros(n, dtype=np.int64)
        # Ring of the odometry's view of the last states (its pose, the wheels' twist), so
        # a tick reads the sample its odometry took at an earlier loop.
        self.ring_x, self.ring_y, self.ring_theta, self.ring_v, self.ring_w = (
            np.zeros((g.ring, n)) for _ in range(5))
        self.odom_x, self.odom_y, self.odom_theta = self.x.copy(), self.y.copy(), self.theta.copy()
        self._store(0)
        # Commands issued (row k + 1 for tick k, clipped to the plant's limits as
        # Powerbot._loop does), row 0 the zero command; and the controller's outputs.
        self.cmd_v, self.cmd_w = np.zeros((ticks + 1, n)), np.zeros((ticks + 1, n))
        self.hist_v_c, self.hist_w_c = np.empty((ticks, n)), np.empty((ticks, n))
        self.hist_x, self.hist_y, self.hist_theta = (np.empty((ticks, n)) for _ in range(3))
        # Controller: STSMC integral terms, the previous command.
        self.int_v, self.int_w = zeros(), zeros()
        self.prev_v = self.prev_w = None

    def _store(self, i: int) -> None:
        r = i % len(self.ring_x)
        self.ring_x[r], self.ring_y[r], self.ring_theta[r] = self.odom_x, self.odom_y, self.odom_theta
        self.ring_v[r], self.ring_w[r] = self.v, self.w

    # --- one control instant (closed_loop.run_closed_loop / control_step) ---------------
    def tick(self, g: _Group, b: _Block, k: int) -> None:
        kb = k - b.k0
        t = float(g.t[k])
        # The newest odometry sample (Powerbot._measure): noise, quantisation, wrap.
        flat = b.odom_flat[kb]
        x = self.ring_x.take(flat)
        y = self.ring_y.take(flat)
        theta = self.ring_theta.take(flat)
        v_o = self.ring_v.take(flat)
        w_o = self.ring_w.take(flat)
        if g.has_noise:
            x += b.noise_x[kb]
            y += b.noise_y[kb]
            theta += b.noise_theta[kb]
        x, y, theta = (_quantise(x, g.q_xy), _quantise(y, g.q_xy), _quantise(theta, g.q_th))
        theta = wrap_angles(theta)
        if g.drifts:
            v_o, w_o = g.gain_v * v_o, g.gain_w * w_o
        # predict_pose: from the sample's stamp to t with its own twist (1), if later.
        dt_odom = t - b.odom_t[kb]
        ahead = g.predict & (dt_odom > 0.0)
        if ahead.any():
            px, py, ptheta = unicycle_steps(x, y, theta, v_o, w_o, dt_odom)
            x, y, theta = (np.where(ahead, px, x), np.where(ahead, py, y),
                           np.where(ahead, ptheta, theta))
        # Tracking error (10) against the reference at t.
        x_e, y_e, theta_e = tracking_errors(x, y, theta, b.x_r[kb], b.y_r[kb], b.theta_r[kb])
        # Command box (Controller.rate_box): within accel dt of the previous command; the
        # first tick ramps from the odometry's twist over one period.
        if self.prev_v is None:
            self.prev_v, self.prev_w, dt = v_o, w_o, 0.0
        else:
            dt = t - float(g.t[k - 1])
        span = dt if dt > 0.0 else g.period
        v_lo, v_hi = _window(self.prev_v, g.g_v_max, g.g_accel_v_max, span)
        w_lo, w_hi = _window(self.prev_w, g.g_w_max, g.g_accel_w_max, span)
        # Sliding surfaces (12), then each segment's law.
        sigma_v = g.g_k1 * x_e
        sigma_w = b.k2[kb] * y_e + g.g_k3 * np.sin(0.5 * theta_e)
        v_raw, w_raw = np.empty(g.n), np.empty(g.n)
        v_r, w_r = b.v_r[kb], b.w_r[kb]
        for kind, feedforward, sl in g._segments:
            if kind == "stsmc":
                self._stsmc(g, sl, feedforward, k == 0, dt, theta_e, v_r, w_r, sigma_v, sigma_w,
                            v_lo, v_hi, w_lo, w_hi, v_raw, w_raw)
            elif kind == "fosmc_bl":
                # FOSMC with boundary layer (27): rho sigma / (|sigma| + eps).
                v_raw[sl] = g.g_rho_v[sl] * sigma_v[sl] / (np.abs(sigma_v[sl]) + g.g_eps_v[sl])
                w_raw[sl] = g.g_rho_w[sl] * sigma_w[sl] / (np.abs(sigma_w[sl]) + g.g_eps_w[sl])
            else:
                # Kanayama 1990 (controllers.kanayama_law).
                vr, te = v_r[sl], theta_e[sl]
                v_raw[sl] = vr * np.cos(te) + g.g_kx[sl] * x_e[sl]
                w_raw[sl] = (w_r[sl] + vr * g.g_ky[sl] * y_e[sl]
                             + np.abs(vr) * g.g_ktheta[sl] * np.sin(te))
        v_c = np.maximum(v_lo, np.minimum(v_hi, v_raw))
        w_c = np.maximum(w_lo, np.minimum(w_hi, w_raw))
        self.prev_v, self.prev_w = v_c, w_c
        self.hist_v_c[k], self.hist_w_c[k] = v_c, w_c
        # Powerbot.command, then the velocity loop's clip to the plant's limits.
        self.cmd_v[k + 1] = np.maximum(-g.plant_v_max, np.minimum(g.plant_v_max, v_c))
        self.cmd_w[k + 1] = np.maximum(-g.plant_w_max, np.minimum(g.plant_w_max, w_c))
        self.hist_x[k], self.hist_y[k], self.hist_theta[k] = self.x, self.y, self.theta

    def _stsmc(self, g, sl, feedforward, first, dt, theta_e, v_r, w_r, sigma_v, sigma_w,
               v_lo, v_hi, w_lo, w_hi, v_raw, w_raw) -> None:
        """Super-twisting (25) on one slice (controllers.Stsmc._law and _integrate)."""
        vr, wr = v_r[sl], w_r[sl]
        ff_v, ff_w = (vr * np.cos(theta_e[sl]), wr) if feedforward else (0.0, 0.0)
        if first:
            init = g.init_ref[sl]
            self.int_v[sl] = np.where(init, _clip(vr - ff_v, g.g_v_max[sl]), self.int_v[sl])
            self.int_w[sl] = np.where(init, _clip(wr - ff_w, g.g_w_max[sl]), self.int_w[sl])
        for sigma, a, b_gain, integral, lo, hi, limit, raw in (
                (sigma_v[sl], g.g_a_v[sl], g.g_b_v[sl], self.int_v, v_lo[sl], v_hi[sl],
                 g.g_v_max[sl], v_raw),
                (sigma_w[sl], g.g_a_w[sl], g.g_b_w[sl], self.int_w, w_lo[sl], w_hi[sl],
                 g.g_w_max[sl], w_raw)):
            sgn = np.sign(sigma)
            ff = ff_v if raw is v_raw else ff_w
            out = ff + a * np.sqrt(np.abs(sigma)) * sgn + integral[sl]
            raw[sl] = out
            # Integral term: Euler step, frozen while it would deepen saturation.
            rate = b_gain * sgn
            frozen = ((out >= hi) & (rate > 0.0)) | ((out <= lo) & (rate < 0.0))
            integral[sl] = np.where(frozen, integral[sl], _clip(integral[sl] + rate * dt, limit))

    # --- one 5 ms velocity loop (Powerbot._loop) ----------------------------------------
    def loop(self, g: _Group, b: _Block, j: int) -> None:
        jb = j - b.j0
        if b.uniform[jb]:
            row = int(b.uniform_row[jb])
            v_c, w_c = self.cmd_v[row], self.cmd_w[row]
        else:
            flat = b.command_flat[jb]
            v_c, w_c = self.cmd_v.take(flat), self.cmd_w.take(flat)
        v, w = self.v, self.w
        # PD with filtered derivative (7), backward Euler (plant._PD).
        e_v, e_w = v_c - v, w_c - w
        self.d_v = (self.d_v + g.kdn_v * (e_v - self.last_v)) / g.den_v
        self.d_w = (self.d_w + g.kdn_w * (e_w - self.last_w)) / g.den_w
        self.last_v, self.last_w = e_v, e_w
        u_v = g.kp_v * e_v + self.d_v
        u_w = g.kp_w * e_w + self.d_w
        # Nominal inverse dynamics (5), tau = B^-1 (C eta + M u).
        force = g.m_nom * u_v
        moment = g.i_nom * u_w
        if g.has_com:
            force = force - g.md_nom * w * w
            moment = moment + g.md_nom * w * v
        tau_r = g.half_r * (force + moment / g.lever)
        tau_l = g.half_r * (force - moment / g.lever)
        # Torque limit (reduced by battery sag), counted, then the actuator lag.
        tmax = g.tmax
        self.saturated += np.maximum(np.abs(tau_r), np.abs(tau_l)) > tmax
        tau_r = np.maximum(-tmax, np.minimum(tmax, tau_r))
        tau_l = np.maximum(-tmax, np.minimum(tmax, tau_l))
        self.tau_r = self.tau_r + g.lag * (tau_r - self.tau_r)
        self.tau_l = self.tau_l + g.lag * (tau_l - self.tau_l)
        # psi (3): disturbance opposing motion along x, moment about z, wheel friction.
        force_d = moment_d = 0.0
        if g.has_dist:
            jb_force = b.force_d[jb]
            force_d = np.where(v >= 0.0, jb_force, -jb_force)
            moment_d = b.moment_d[jb]
        if g.has_friction:
            u_r = v + g.lever * w
            u_l = v - g.lever * w
            f_r = g.half_c * np.sign(u_r) + g.half_b * u_r
            f_l = g.half_c * np.sign(u_l) + g.half_b * u_l
            force_d = force_d + (f_r + f_l)
            moment_d = moment_d + g.lever * (f_r - f_l)
        # Dynamics (2) solved for eta' (plant.forward_dynamics), Euler step.
        force = (self.tau_r + self.tau_l) / g.radius
        moment = g.lever * (self.tau_r - self.tau_l) / g.radius
        if g.has_com:
            force = force + g.md_true * w * w
            moment = moment - g.md_true * w * v
        if g.has_dist or g.has_friction:
            force = force - force_d
            moment = moment - moment_d
        lp = g.lp
        self.v = v + force / g.m_true * lp
        self.w = w + moment / g.i_true * lp
        # Kinematics (1) over the loop at the mean twist; slip and the odometry's drift.
        v_mid, w_mid = 0.5 * (v + self.v), 0.5 * (w + self.w)
        if g.drifts:
            self.x, self.y, self.theta = unicycle_steps(self.x, self.y, self.theta,
                                                        g.keep * v_mid, g.keep * w_mid, lp)
            self.odom_x, self.odom_y, self.odom_theta = unicycle_steps(
                self.odom_x, self.odom_y, self.odom_theta, g.gain_v * v_mid, g.gain_w * w_mid, lp)
        else:
            self.x, self.y, self.theta = unicycle_steps(self.x, self.y, self.theta, v_mid, w_mid, lp)
            self.odom_x, self.odom_y, self.odom_theta = self.x, self.y, self.theta
        self._store(j + 1)


def _clip(value, limit):
    """controllers._clip: ``max(-limit, min(limit, value))``."""
    return np.maximum(-limit, np.minimum(limit, value))


def _window(prev, limit, accel, dt):
    """controllers._window: ``[-limit, limit]`` intersected with ``prev +- accel dt``."""
    prev = _clip(prev, limit)
    step = accel * dt
    return np.maximum(-limit, prev - step), np.minimum(limit, prev + step)


def _quantise(values: np.ndarray, quantum: np.ndarray) -> np.ndarray:
    """Powerbot._measure: ``round(x / q) q`` where ``q > 0`` (half to even, as ``round``)."""
    on = quantum > 0.0
    safe = np.where(on, quantum, 1.0)
    return np.where(on, np.rint(values / safe) * safe, values)


__all__ = ["BatchResult", "gauss_sequence", "odometry_states", "run_batch", "run_chunk",
           "split_chunks"]
