"""The recorder under load, stopped by a signal: the one scenario of the recorder's tests.

:func:`record_and_signal` records the load publisher
(:func:`dwmr_stsmc.testing.load_publisher.recording_under_load`: ``odom`` and ``cmd_vel`` at
``rate`` each) into ``tmp/bag`` and sends the recorder a signal: ``after_s`` s into the
publishing (a kill or an interrupt mid-run), or once the publisher is done (a recording
finished by SIGINT or SIGTERM). ``while_recording(rec, pub)`` runs first, while it records
(what a tool does to the live bag), its dict of figures returned with the rest.
"""

from __future__ import annotations

import shutil
import time

from dwmr_stsmc.ros.process.procs import signal_then_kill
from dwmr_stsmc.testing.load_publisher import recording_under_load

from .nodes import own_env

DONE = r'"event": "done"'
SIGNAL_GRACE_S = 20.0   # for the recorder to exit on the signal (then SIGKILL)
# The recorder stopped mid-run at 1,000 messages a second (issue 4): 500 per topic, for
# 4 s, the signal 2.5 s in (the recorder flushes every 0.5 s: at most the last second lost).
MID_RUN = {"rate": 500.0, "duration": 4.0, "after_s": 2.5}


def record_and_signal(tmp, sig: int, *, rate: float, duration: float,
                      after_s: float | None = None, while_recording=None,
                      **recording) -> dict:
    """Record (``recording``: more options of ``recording_under_load``, such as ``topics``,
    ``publisher`` or the recorder's parameters) and stop the recorder with ``sig``: see
    the module docstring.

    Returns the ``bag``; ``signal_ns``, when the signal went (wall clock); ``code``, the
    recorder's exit code; ``recorder`` and ``publisher`` (their ``NodeProcess``);
    ``start`` and ``done``, the publisher's first and last events; ``published_before``,
    how many odometry messages it had sent before the signal; ``running_at_signal``,
    whether the recorder still ran when the signal was sent; and what ``while_recording``
    returned.
    """
    bag = tmp / "bag"
    run = {}
    with own_env() as env:
        with recording_under_load(bag, env, log_dir=tmp, rate=rate, duration=duration,
                                  **recording) as (rec, pub):
            if while_recording is not None:
                run.update(while_recording(rec, pub))
            if after_s is None:
                pub.wait_for_log(DONE, timeout=60.0)
                pub.wait(20.0)
            else:
                time.sleep(after_s)
            run["running_at_signal"] = rec.running
            signal_ns = time.time_ns()
            code = rec.stop(signal_then_kill(sig, SIGNAL_GRACE_S))
            pub.wait_for_log(DONE, timeout=30.0)
            pub.wait(20.0)
    events = pub.json_events()
    done = events[-1]
    run.update(bag=bag, signal_ns=signal_ns, code=code, recorder=rec, publisher=pub,
               start=events[0], done=done,
               published_before=sum(1 for s in done["stamps"] if s < signal_ns))
    return run


def own_copy(run: dict, tmp) -> dict:
    """``run`` with its bag copied into ``tmp`` (a test that repairs it leaves the shared
    one as the recorder left it)."""
    bag = tmp / "bag"
    shutil.copytree(run["bag"], bag)
    return {**run, "bag": bag}
