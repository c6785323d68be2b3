"""A ``dwmr experiment`` whose controller stalls for longer than the simulator's lockstep
wait (0.5 s of wall time) says so.

The simulator then advances without the tick's command (``lockstep_timeouts``), and the run
is no longer the lockstep the offline core computes: four runs at once on two cores
(``--jobs 4``) did this, and their figures differed from the core's by up to 3 % with
nothing but a recorder warning on the screen. The controller process is stopped here with
SIGSTOP for 0.8 s in the middle of a run (a real run, as a subprocess: four node processes
over DDS), and the command must print one warning line that names the cause, and still
finish its run (exit 0).
"""

import json
import os
import signal
import subprocess
import time

import psutil

from support.paths import DWMR

RUN = ["experiment", "--trajectory", "C1", "--controller", "stsmc", "--duration", "60",
       "--no-plots", "--no-compare", "--json"]
STALL_S = 0.8      # > the simulator's 0.5 s wait for a command


def _children(parent: int, name: str) -> list[int]:
    """Node processes of ``parent`` named ``name`` (forked from its zygote,
    ros/process/procs.py)."""
    return [p.pid for p in psutil.Process(parent).children(recursive=True)
            if p.name() == name]


def _wait_for(predicate, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


def test_a_stalled_controller_is_reported_as_a_broken_lockstep(tmp_path):
    proc = subprocess.Popen([DWMR, *RUN, "--out", str(tmp_path)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    sim_log = tmp_path / "C1_stsmc" / "logs" / "simulator.log"
    try:
        assert _wait_for(lambda: sim_log.is_file() and "running" in sim_log.read_text(), 120.0), \
            "the run never started"
        (ctrl,) = _children(proc.pid, "controller")
        time.sleep(0.3)                     # well inside the run (60 s of sim time)
        os.kill(ctrl, signal.SIGSTOP)
        time.sleep(STALL_S)
        os.kill(ctrl, signal.SIGCONT)
        out, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    warnings = [line for line in err.splitlines() if "warning: the simulator advanced" in line]
    print("\n".join(warnings))
    assert proc.returncode == 0, err[-2000:]
    row = json.loads(out)
    assert row["lockstep_timeouts"] >= 1
    assert len(warnings) == 1 and "without the controller's command" in warnings[0]
    assert "Traceback" not in err
