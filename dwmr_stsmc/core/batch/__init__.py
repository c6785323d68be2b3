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

The state-independent inputs of the odometry (its sampling loops, its noise) are in
:mod:`.batch_inputs`; the states and their step (a control instant, a velocity loop) in
:mod:`.batch_state`.

Chunks for a process pool or a cluster: :func:`split_chunks` and :func:`run_chunk` take
and return plain picklable values; a run's result does not depend on which other runs
share its chunk (every operation is element-wise), so any split gives the same bits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple, Sequence

import numpy as np

from dwmr_stsmc.core.batch.inputs import SLACK, gauss_sequence, odometry_noise, odometry_states
from dwmr_stsmc.core.batch.state import BatchState
from dwmr_stsmc.core.closed_loop import control_steps
from dwmr_stsmc.core.controllers import PARAMETERS, check_k2_direction
from dwmr_stsmc.core.errors import ConfigError, DwmrError
from dwmr_stsmc.core.following import spell_ticks
from dwmr_stsmc.core.metrics import summarize
from dwmr_stsmc.core.trajectories import sample_many

if TYPE_CHECKING:  # the run configuration; only its build(), duration, control_period, predict
    from dwmr_stsmc.core.run_config import RunConfig

BLOCK_TICKS = 200  # control instants whose state-independent inputs are prepared at once


@dataclass(frozen=True)
class BatchResult:
    """The metrics of each run (the keys of ``RunConfig.run().metrics``), in input order."""

    metrics: tuple[dict, ...]


def run_batch(experiments: Sequence[RunConfig], *, block_ticks: int = BLOCK_TICKS) -> BatchResult:
    """Simulate every experiment; raises the error its ``build()`` or the scalar loop would
    raise for a bad configuration, prefixed with the run's index."""
    runs = [_prepare(index, exp) for index, exp in enumerate(experiments)]
    grids: dict[tuple, list[_Run]] = {}
    for run in runs:
        grids.setdefault(run.grid, []).append(run)
    metrics: list = [None] * len(runs)
    for grid, members in grids.items():
        for run, figures in zip(members, _Group(grid, members).simulate(block_ticks), strict=True):
            metrics[run.index] = figures
    return BatchResult(tuple(metrics))


def split_chunks(experiments: Sequence[RunConfig],
                 size: int) -> tuple[tuple[RunConfig, ...], ...]:
    """Consecutive chunks of at most ``size`` runs (hundreds make a task worth sending)."""
    if size < 1:
        raise ConfigError(f"chunk size must be >= 1, got {size}")
    items = tuple(experiments)
    return tuple(items[i:i + size] for i in range(0, len(items), size))


def run_chunk(chunk: Sequence[RunConfig]) -> tuple[dict, ...]:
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


def _prepare(index: int, exp: RunConfig) -> _Run:
    """The run's validated objects, from ``RunConfig.build()`` like the scalar loop."""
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
            noise.append(odometry_noise(u, len(states), generator))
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
        s = BatchState(self)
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
        spells = spell_ticks(s.hist_c[:, :n], s.hist_c[:, n:], s.hist_twist[:, :n],
                             s.hist_twist[:, n:], self.period)
        for i in range(n):
            figures = summarize(rel_t, np.ascontiguousarray(e[:, i]), err[:, 2 * n + i],
                                s.hist_c[:, i], s.hist_c[:, n + i])
            figures["torque_saturated_s"] = int(s.saturated[i]) * self.lp
            figures.update({"hold_spell_s": float(spells["hold_spell_s"][i]),
                            "held_ticks": int(spells["held_ticks"][i]),
                            "slow_spell_s": float(spells["slow_spell_s"][i]),
                            "slowed_ticks": int(spells["slowed_ticks"][i])})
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


__all__ = ["BatchResult", "gauss_sequence", "odometry_states", "run_batch", "run_chunk",
           "split_chunks"]
