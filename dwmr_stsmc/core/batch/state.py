"""The batch engine's states and their step: one control instant (``closed_loop.py``,
``controllers.py``) and one 5 ms velocity loop (``Powerbot._loop``) for every run of a
time grid at once, each a flat numpy array, with the scalar code's operations in its
order so that the bits agree. The grid's constants and schedules (``_Group``) and a block's
state-independent inputs (``_Block``) come from :mod:`dwmr_stsmc.core.batch`.
"""

from __future__ import annotations

import numpy as np

from dwmr_stsmc.core.geometry import tracking_errors, unicycle_steps, wrap_angles


class BatchState:
    """The runs' states, their command history and what the metrics need. ``g`` below is
    the time grid's constants and schedules (``batch._Group``), ``b`` the block of ticks'
    state-independent inputs (``batch._Block``)."""

    def __init__(self, g) -> None:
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
        self.hist_twist = np.empty((ticks, 2 * n))     # the odometry's (core.following)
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
    def tick(self, g, b, k: int) -> None:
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
        self.hist_twist[k] = twist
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

    def _stsmc(self, g, sl: slice, pair, feedforward: bool, first: bool, dt: float,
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
            integral[:] = np.where(pair(g.init_ref2, sl), _saturate(eta_r - ff, limit), integral)
        sgn = np.sign(sigma)
        raw = ff + pair(g.st_a, sl) * np.sqrt(np.abs(sigma)) * sgn + integral
        rate = pair(g.st_b, sl) * sgn
        frozen = ((raw >= hi) & (rate > 0.0)) | ((raw <= lo) & (rate < 0.0))
        integral[:] = np.where(frozen, integral, _saturate(integral + rate * dt, limit))
        return raw

    # --- one 5 ms velocity loop (Powerbot._loop) ----------------------------------------
    def loop(self, g, b, j: int) -> None:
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


def _saturate(value, limit):
    """geometry.saturate, element-wise: ``max(-limit, min(limit, value))``."""
    return np.maximum(-limit, np.minimum(limit, value))


def _window(prev, limit, neg_limit, accel, dt):
    """controllers._window, element-wise: ``[-limit, limit]`` intersected with
    ``prev +- accel dt``."""
    prev = np.maximum(neg_limit, np.minimum(limit, prev))
    step = accel * dt
    return np.maximum(neg_limit, prev - step), np.minimum(limit, prev + step)


__all__ = ["BatchState"]
