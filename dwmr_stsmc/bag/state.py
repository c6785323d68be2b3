"""``controller_state``: the controller node's internals, one message per tick -- its layout.

The one statement of that layout, for the node that writes it (:mod:`dwmr_stsmc.ros`), the
bag decoders, the synthetic recordings and the benchmarks. The message is a
``std_msgs/Float64MultiArray`` with one dimension whose label is the comma-separated
field names :data:`STATE_FIELDS`, in this order:

===================  ======================================================================
stamp_sec            the control instant on the controller's clock: whole seconds
stamp_nsec           ... and nanoseconds (both integers, exact in float64)
x_e y_e              tracking error (10) in the robot frame, m (from the pose the controller
                     used)
theta_e              heading error (10), rad
e                    sqrt(x_e^2 + y_e^2), m
sigma_v sigma_w      sliding surfaces (12)
int_v int_w          the STSMC integral terms v_2, w_2 of (25) (0 for the other controllers)
v_raw w_raw          the command before the limits, m/s, rad/s
v_cmd w_cmd          the command published, m/s, rad/s
period               measured time since the previous tick, s
odom_age             control instant minus the stamp of the odometry used, s
s_sec                the progress time s the reference was taken at, on the controller's
s_nsec               clock: whole seconds and nanoseconds (integers, as the stamp); the
                     stamp minus s is the delay accumulated under speed limits
ds_dt                the progress rate ds/dt in [0, 1] (1: on schedule) that scaled the
                     reference's velocities
held                 1 at a tick whose robot was held (status HELD: it did not follow the
                     commands, or a collision monitor said STOP), else 0
===================  ======================================================================

Fields that do not exist at a tick (no reference, stale odometry) are NaN; the command
published never is.

Time is integer nanoseconds, ``t_ns = stamp_sec * 10**9 + stamp_nsec`` exactly: a float64
holds integers only up to 2**53, and epoch nanoseconds are about 1.8e18, so one float field
could not hold the stamp. Bags recorded before these two fields have one field ``t``
(float seconds; at epoch times its steps are 0.2 us): they are still read, their times
marked as not exact (:func:`state_time_ns`), and the tools snap those to the stamps they
approximate (:func:`dwmr_stsmc.analysis.evaluate.snap_times`). Bags recorded before the
progress fields (:data:`PROGRESS_FIELDS`) lack them: they were on schedule
(:func:`state_delay_ns`).
"""

from __future__ import annotations

import numpy as np

STATE_TYPE = "std_msgs/msg/Float64MultiArray"
STATE_FIELDS = ("stamp_sec", "stamp_nsec", "x_e", "y_e", "theta_e", "e", "sigma_v", "sigma_w",
                "int_v", "int_w", "v_raw", "w_raw", "v_cmd", "w_cmd", "period", "odom_age",
                "s_sec", "s_nsec", "ds_dt", "held")
STATE_LABEL = ",".join(STATE_FIELDS)
STAMP_FIELDS = ("stamp_sec", "stamp_nsec")
LEGACY_TIME_FIELD = "t"      # float seconds, in bags recorded before STAMP_FIELDS
PROGRESS_FIELDS = ("s_sec", "s_nsec", "ds_dt", "held")    # absent in bags recorded before them
HELD_FIELD = "held"     # and absent in some that have the other three: read it by label


def state_row(t_ns: int, **fields: float) -> tuple[float, ...]:
    """The values of one message, in the order of :data:`STATE_FIELDS`: the control instant
    ``t_ns`` (integer ns) and every other field by name (``ValueError`` if one is missing
    or unknown)."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    fields["stamp_sec"], fields["stamp_nsec"] = sec, nsec
    if len(fields) != len(STATE_FIELDS) or not all(n in fields for n in STATE_FIELDS):
        raise ValueError(f"controller_state fields {sorted(fields)} are not {STATE_FIELDS}")
    return tuple(float(fields[n]) for n in STATE_FIELDS)


def time_fields(labels) -> tuple[str, ...]:
    """The fields that hold the time in a message labelled ``labels``: :data:`STAMP_FIELDS`,
    or ``("t",)`` in older bags; ``()`` if neither is there."""
    if all(n in labels for n in STAMP_FIELDS):
        return STAMP_FIELDS
    return (LEGACY_TIME_FIELD,) if LEGACY_TIME_FIELD in labels else ()


def state_time_ns(fields) -> tuple:
    """``(t_ns, exact)``: the control instants of ``fields`` (one message's values by name,
    or columns of them as numpy arrays) as integer ns, and whether they are exact (from
    :data:`STAMP_FIELDS`) or rounded from an older bag's float ``t``. ``KeyError`` if
    neither is there."""
    if all(n in fields for n in STAMP_FIELDS):
        sec, nsec = fields["stamp_sec"], fields["stamp_nsec"]
        if isinstance(sec, np.ndarray):
            return sec.astype(np.int64) * 1_000_000_000 + np.asarray(nsec).astype(np.int64), True
        return int(sec) * 1_000_000_000 + int(nsec), True
    t = fields[LEGACY_TIME_FIELD]
    if isinstance(t, np.ndarray):
        return np.round(t * 1e9).astype(np.int64), False
    return round(t * 1e9), False


def state_delay_ns(t_ns: np.ndarray, fields) -> np.ndarray:
    """The delay accumulated at each control instant ``t_ns`` (integer ns, as from
    :func:`state_time_ns`): the stamp minus the progress time of :data:`PROGRESS_FIELDS` in
    ``fields`` (columns by name), as float ns; NaN where no reference was followed, and
    zeros for a bag recorded before those fields."""
    t_ns = np.asarray(t_ns, dtype=np.int64)
    if not all(n in fields for n in PROGRESS_FIELDS[:2]):
        return np.zeros(t_ns.shape)
    sec, nsec = np.asarray(fields["s_sec"]), np.asarray(fields["s_nsec"])
    valid = np.isfinite(sec) & np.isfinite(nsec)
    s_ns = (np.where(valid, sec, 0).astype(np.int64) * 1_000_000_000
            + np.where(valid, nsec, 0).astype(np.int64))
    return np.where(valid, (t_ns - s_ns).astype(float), np.nan)


__all__ = ["HELD_FIELD", "LEGACY_TIME_FIELD", "PROGRESS_FIELDS", "STAMP_FIELDS", "STATE_FIELDS",
           "STATE_LABEL", "STATE_TYPE", "state_delay_ns", "state_row", "state_time_ns",
           "time_fields"]
