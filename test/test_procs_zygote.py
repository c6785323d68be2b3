"""Node processes forked from the zygote (``dwmr experiment``'s starts, issue 10) are the
node processes ``python -m`` would start: their own session, environment, domain and log,
real DDS, the same exit codes, and stopped by the kernel when whoever started them dies."""

import os
import signal
import subprocess
import sys
import time

import psutil
import pytest
from diagnostic_msgs.msg import DiagnosticArray

from dwmr_stsmc.ros import adapters
from dwmr_stsmc.ros.probe import Probe
from dwmr_stsmc.ros.procs import NodeGroup, NodeProcessError, Zygote
from dwmr_stsmc.rosenv import claim_domain_id, release_domain_id


@pytest.fixture
def group(tmp_path):
    domain = claim_domain_id()
    with Zygote() as zygote, NodeGroup(tmp_path, domain, zygote=zygote) as nodes:
        yield zygote, nodes
    release_domain_id(domain)


def test_a_forked_node_is_the_node_a_process_would_be(group):
    zygote, nodes = group
    t0 = time.monotonic()
    ctrl = nodes.start("controller", params={"controller": "fosmc_bl", "use_sim_time": False})
    ctrl.wait_ready(30.0)
    ready_s = time.monotonic() - t0
    sim = nodes.start("simulator", name="sim2")
    sim.wait_ready(30.0)
    assert psutil.Process(ctrl.pid).ppid() == zygote._proc.pid
    assert os.getsid(ctrl.pid) == ctrl.pid                   # a session of its own
    assert [psutil.Process(n.pid).name() for n in (ctrl, sim)] == ["controller", "sim2"]
    assert "ready: fosmc_bl every 15.0 ms" in ctrl.log_text()   # its params file, its log
    assert "[sim2]" in sim.log_text()                            # its remapped name
    # Real DDS in the group's domain (the environment of the request, not the zygote's:
    # /proc/<pid>/environ still shows the zygote's, which rcl does not read).
    with Probe(nodes.domain_id) as probe:
        diags = probe.subscribe("/diagnostics", DiagnosticArray)
        assert probe.spin_until(lambda: any(
            adapters.diagnostics_values(m, "controller") for m in diags.messages), 20.0)
    codes = nodes.stop()
    print(f"controller forked and ready in {ready_s:.2f} s (the zygote's imports included); "
          f"exit codes {codes}")
    assert codes == {"sim2": 0, "controller": 0}
    assert "stopped (SIGINT): zero command published" in ctrl.log_text()


def test_exit_codes_come_back_as_from_a_process(group):
    _, nodes = group
    bad = nodes.start("controller", name="bad", params={"no_such_gain": 1.0,
                                                        "strict_parameters": True})
    assert bad.wait(30.0) == 2
    assert "[bad]: cannot start" in bad.log_text() and "Traceback" not in bad.log_text()
    node = nodes.start("reference", name="killed")
    node.wait_ready(30.0)
    node.kill()
    assert node.wait(10.0) == -signal.SIGKILL and not node.running


def test_the_nodes_stop_when_the_zygote_is_killed(group):
    zygote, nodes = group
    node = nodes.start("simulator")
    node.wait_ready(30.0)
    os.kill(zygote._proc.pid, signal.SIGKILL)
    assert node.wait(10.0) is not None, "the node outlived its zygote"
    assert "stopped (SIGTERM)" in node.log_text()
    with pytest.raises(NodeProcessError, match="was stopped: the zygote its nodes"):
        nodes.check_alive()
    with pytest.raises(NodeProcessError, match="zygote"):
        nodes.start("controller", name="after")


STARTER = """
import sys, time
from pathlib import Path
from dwmr_stsmc.ros.procs import NodeGroup, Zygote
from dwmr_stsmc.rosenv import claim_domain_id
zygote = Zygote()
group = NodeGroup(Path(sys.argv[1]), claim_domain_id(), zygote=zygote)
node = group.start("simulator")
node.wait_ready(60.0)
print(node.pid, zygote._proc.pid, flush=True)
time.sleep(600)
"""


def test_the_zygote_and_its_nodes_stop_when_their_starter_is_killed(tmp_path):
    """As for a node started as a process (test_faults_processes.py): a tool SIGKILLed
    mid-run leaves nothing running. Its zygote reads end-of-file and ends; the kernel then
    sends the node SIGTERM."""
    starter = subprocess.Popen([sys.executable, "-c", STARTER, str(tmp_path)],
                               stdout=subprocess.PIPE, text=True)
    pids = []
    try:
        pids = [int(p) for p in starter.stdout.readline().split()]
        starter.kill()
        starter.wait(10.0)
        killed = time.monotonic()
        while time.monotonic() - killed < 10.0 and any(psutil.pid_exists(p) and psutil.Process(
                p).status() != psutil.STATUS_ZOMBIE for p in pids):
            time.sleep(0.05)
        gone_s = time.monotonic() - killed
        log = (tmp_path / "simulator.log").read_text()
        print(f"starter SIGKILLed: its zygote and simulator gone {gone_s * 1e3:.0f} ms later; "
              f"the log ends: {log.strip().splitlines()[-1]}")
        assert gone_s < 10.0, f"{pids} outlived their starter"
        assert "stopped (SIGTERM)" in log
    finally:
        starter.kill()
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
