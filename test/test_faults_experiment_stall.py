"""A ``dwmr experiment`` whose controller stalls for longer than the simulator's lockstep
wait (0.5 s of wall time) fails, naming the instant; ``--allow-timeouts`` keeps the run.

The simulator then advances without the tick's command (``lockstep_timeouts``), and the run
is no longer the lockstep the offline core computes (figures up to 3 % off the core's). The
controller process is stopped here with SIGSTOP for 0.8 s in the middle of a run (a real
run, as a subprocess: four node processes over DDS). The command must end with one error
line that names the first instant not answered and exit 1; with ``--allow-timeouts`` print
one warning line instead and finish the run (exit 0).
"""

import json
import os
import re
import signal
import subprocess
import time

import psutil

from support.nodes import wait_for
from support.paths import DWMR

RUN = ["experiment", "--trajectory", "C1", "--controller", "stsmc", "--duration", "60",
       "--no-plots", "--no-compare", "--json"]
STALL_S = 0.8      # > the simulator's 0.5 s wait for a command


def _children(parent: int, name: str) -> list[int]:
    """Node processes of ``parent`` named ``name`` (forked from its zygote,
    ros/process/procs.py)."""
    return [p.pid for p in psutil.Process(parent).children(recursive=True)
            if p.name() == name]


def _stalled_run(tmp_path, *options) -> tuple[int, str, str]:
    """The run with its controller stopped for STALL_S: (exit code, stdout, stderr)."""
    proc = subprocess.Popen([DWMR, *RUN, *options, "--out", str(tmp_path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sim_log = tmp_path / "C1_stsmc" / "logs" / "simulator.log"
    try:
        assert wait_for(lambda: sim_log.is_file() and "running" in sim_log.read_text(), 120.0), \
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
    return proc.returncode, out, err


def test_a_stalled_controller_fails_the_run_naming_the_instant(tmp_path):
    code, out, err = _stalled_run(tmp_path)
    print(err.splitlines()[-1] if err else "")
    assert code == 1, err[-2000:]
    assert out == ""
    last = err.splitlines()[-1]
    assert last.startswith("dwmr experiment: error: C1_stsmc: lockstep timeout: the simulator "
                           "advanced"), last
    assert re.search(r"first at t = \d+\.\d{3} s of sim time", last), last
    assert "--allow-timeouts" in last
    assert (tmp_path / "C1_stsmc" / "figures.json").is_file()    # the run is kept to look at
    assert "Traceback" not in err


def test_allow_timeouts_keeps_the_run_with_one_warning(tmp_path):
    code, out, err = _stalled_run(tmp_path, "--allow-timeouts")
    warnings = [line for line in err.splitlines() if "warning: the simulator advanced" in line]
    print("\n".join(warnings))
    assert code == 0, err[-2000:]
    row = json.loads(out)
    assert row["lockstep_timeouts"] >= 1
    assert row["lockstep_timeout_first_s"] > 2.0          # an instant of the run (START_TIME)
    assert len(warnings) == 1 and "without the controller's command, first at t = " in warnings[0]
    assert "Traceback" not in err
