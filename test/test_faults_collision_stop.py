"""A collision monitor stops the robot for 5 s: the controller holds the reference until the
robot moves again, and then tracks as before.

C1 with STSMC through ROS in lockstep (``dwmr experiment``'s run: four node processes over
DDS), with a gate (:mod:`dwmr_stsmc.testing.gate`) between the controller's ``cmd_vel`` and
the simulator that passes zero from t = 20 s to t = 25 s of the trajectory, and the
controller's ``dist_stop`` at its default 1 m. Measured from the bag's ``controller_state``
(the controller's own stamps): no TOO_FAR latch; every command within the rate limits; the
error against the reference as followed (the controller's ``e``) back within twice the
undisturbed steady e_rms within 3 s of the release; the rate back to 1 and the reference's
end delayed by the stop, less the time the reference ran on before the hold, plus the
rate's ramps. Figures printed (``pytest -s``).
"""

import re
from pathlib import Path

import numpy as np
import pytest

from dwmr_stsmc.analysis.evaluate import evaluate_bag
from dwmr_stsmc.analysis.ros_run import START_TIME, RunSpec, run_experiment
from dwmr_stsmc.core.closed_loop import CONTROL_PERIOD
from dwmr_stsmc.core.controllers import PARAMETERS
from dwmr_stsmc.core.run_config import RunConfig
from support.nav2 import require_nav2_msgs

DURATION = 35.0             # s of trajectory: enough for the steady state after the release
STOP = (20.0, 25.0)         # s of trajectory time: the gate passes zero
RECOVER_S = 3.0             # the error is back this long after the release
ACCEL_V = PARAMETERS["accel_v_max"].default
ACCEL_W = PARAMETERS["accel_w_max"].default

pytestmark = pytest.mark.usefixtures("isolated_process")


def _rms(values) -> float:
    return float(np.sqrt(np.mean(np.square(values))))


@pytest.mark.parametrize("published", [False, True], ids=["odometry_alone", "monitor_state"])
def test_a_five_second_stop_holds_the_reference_and_tracking_resumes(tmp_path, published):
    """Without the gate's state the hold is seen in the odometry (hold_detect_time after
    the stop); with it, the STOP holds at the tick that hears it."""
    from dwmr_stsmc.bag import decode_controller_state, open_bag

    if published:
        require_nav2_msgs()
    spec = RunSpec(RunConfig.of("C1", "stsmc", duration=DURATION), dist_stop=1.0,
                   relay="gate", relay_params=(
                       ("times", [START_TIME + STOP[0], START_TIME + STOP[1]]),
                       ("factors", [0.0, 1.0]),
                       *([("state_topic", "collision_monitor_state")] if published else ())))
    ros = run_experiment(spec, tmp_path)
    log = (Path(ros["out"]) / "logs" / "controller.log").read_text()
    with open_bag(ros["bag"]) as bag:
        raw = bag.read(["/controller_state"])
        state = decode_controller_state(raw["/controller_state"], bag, names=(
            "e", "v_cmd", "w_cmd", "s_sec", "s_nsec", "ds_dt", "int_v", "held"))
    c = state.columns
    t = (state.t_ns - round(START_TIME * 1e9)) * 1e-9      # trajectory time
    delay = (state.t_ns - (c["s_sec"] * 1e9 + c["s_nsec"])) * 1e-9
    rate, e = c["ds_dt"], c["e"]
    waiting = np.flatnonzero(rate == 0.0)
    released = t[waiting[-1]] + CONTROL_PERIOD          # the reference moves on again
    steady = _rms(e[(t >= 5.0) & (t < STOP[0])])
    # The error's 1 s RMS, from the release on: the first time it is back within twice the
    # undisturbed one for good.
    window = int(round(1.0 / CONTROL_PERIOD))
    after = t >= released
    rolling = np.sqrt(np.convolve(e[after] ** 2, np.ones(window) / window, mode="valid"))
    above = np.flatnonzero(rolling > 2.0 * steady)
    back_s = 0.0 if above.size == 0 else (above[-1] + window) * CONTROL_PERIOD
    dv = np.abs(np.diff(c["v_cmd"])) / np.diff(t)
    dw = np.abs(np.diff(c["w_cmd"])) / np.diff(t)
    held = re.findall(r"\]: held: ", log)
    # The hold: from the odometry hold_detect_time (0.3 s) and a tick or two after the stop;
    # from the monitor's STOP, within the two ticks its message may take.
    held_at = t[np.flatnonzero(c["ds_dt"] < 1.0)[0]] - STOP[0]
    print(f"monitor state {'published' if published else 'not published'}; "
          f"stop {STOP[0]:g}-{STOP[1]:g} s: held {len(held)} time(s), {held_at:.3f} s after it; "
          f"the reference waiting "
          f"from {t[waiting[0]]:.3f} s to {released:.3f} s; e max {np.nanmax(e):.3f} m "
          f"(dist_stop 1 m); undisturbed e_rms {steady:.2e} m, back within twice it "
          f"{back_s:.2f} s after the release, {_rms(e[t >= released + RECOVER_S]):.2e} m from "
          f"{RECOVER_S:g} s after it; largest command steps {dv.max():.2f} m/s^2, "
          f"{dw.max():.2f} rad/s^2 (limits {ACCEL_V:g}, {ACCEL_W:g}); at the end ds/dt "
          f"{rate[-1]:g}, the reference {delay[-1]:.3f} s behind schedule (its end as much "
          f"later); held_ticks {ros['held_ticks']}; least v_cmd while held "
          f"{c['v_cmd'][waiting].min():.4f} m/s")
    assert "too_far" not in log and "TOO_FAR" not in log
    monitored = re.findall(r"collision monitor: STOP", log)
    assert len(monitored) == (1 if published else 0)
    assert (0.0 <= held_at <= 0.05) if published else (0.3 <= held_at <= 0.6)
    # The reference waits ahead of the robot, never behind it: no command backwards.
    assert c["v_cmd"][waiting].min() >= 0.0
    assert len(held) == 1 and ros["lockstep_timeouts"] == 0
    assert dv.max() <= ACCEL_V * (1 + 1e-6) and dw.max() <= ACCEL_W * (1 + 1e-6)
    assert back_s <= RECOVER_S
    assert rate[-1] == 1.0
    # The stop, less the time the reference ran on before the hold (the robot's braking and
    # hold_detect_time: about 0.5 s), plus the ramps of the rate (within 0.1 s of the stop and
    # 0.5 m/s^2 from the release: about 0.5 s).
    assert 5.0 <= delay[-1] <= 6.5
    # dwmr eval reads the same from the bag: the delay at the end and the held ticks.
    figures = evaluate_bag(ros["bag"])
    assert figures["delay_s"] == pytest.approx(delay[-1], abs=1e-9)
    assert figures["held_ticks"] == np.count_nonzero(c["held"] == 1.0) == ros["held_ticks"]


SLOW = (20.0, 30.0)         # s of trajectory time: the gate passes 30 % of each command


def test_a_slowdown_to_30_percent_slows_the_reference_and_it_is_tracked(tmp_path):
    """collision_monitor's SLOWDOWN (its state carries no share) for 10 s: the controller
    sees the share in the robot's response and slows the reference to it; the error against
    the slowed reference, once the slowed loop has settled (the slowdown's second half), is
    within twice the undisturbed; every command within the rate limits; no TOO_FAR."""
    from dwmr_stsmc.bag import decode_controller_state, open_bag

    spec = RunSpec(RunConfig.of("C1", "stsmc", duration=45.0), dist_stop=1.0,
                   relay="gate", relay_params=(
                       ("times", [START_TIME + SLOW[0], START_TIME + SLOW[1]]),
                       ("factors", [0.3, 1.0])))
    ros = run_experiment(spec, tmp_path)
    log = (Path(ros["out"]) / "logs" / "controller.log").read_text()
    with open_bag(ros["bag"]) as bag:
        raw = bag.read(["/controller_state"])
        state = decode_controller_state(raw["/controller_state"], bag, names=(
            "e", "v_cmd", "w_cmd", "ds_dt", "held"))
    c = state.columns
    t = (state.t_ns - round(START_TIME * 1e9)) * 1e-9
    e, rate, v = c["e"], c["ds_dt"], c["v_cmd"]
    steady = (t >= SLOW[0] + 5.0) & (t < SLOW[1])
    free = (t >= 5.0) & (t < SLOW[0])
    after = (t >= SLOW[1] + 5.0)
    dv = np.abs(np.diff(v)) / np.diff(t)
    dw = np.abs(np.diff(c["w_cmd"])) / np.diff(t)
    print(f"slowdown to 30 % from {SLOW[0]:g} to {SLOW[1]:g} s: ds/dt {rate[steady].mean():.3f} "
          f"in its second half, {rate[-1]:g} at the end; command at most "
          f"{v[steady].max():.3f} m/s there; e_rms {_rms(e[steady]):.2e} m there, undisturbed "
          f"{_rms(e[free]):.2e} m, {_rms(e[after]):.2e} m from 5 s after; e max "
          f"{np.nanmax(e):.3f} m; largest command steps {dv.max():.2f} m/s^2, "
          f"{dw.max():.2f} rad/s^2; held ticks {int(np.count_nonzero(c['held'] == 1.0))}")
    assert "too_far" not in log and ros["lockstep_timeouts"] == 0
    assert np.count_nonzero(c["held"] == 1.0) == 0
    assert abs(rate[steady].mean() - 0.3) < 0.03 and v[steady].max() < 0.6
    assert _rms(e[steady]) <= 2.0 * _rms(e[free])
    assert rate[-1] == 1.0 and _rms(e[after]) <= 2.0 * _rms(e[free])
    assert dv.max() <= ACCEL_V * (1 + 1e-6) and dw.max() <= ACCEL_W * (1 + 1e-6)
