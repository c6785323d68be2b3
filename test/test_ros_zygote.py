"""Node processes forked from the zygote (``dwmr experiment``'s starts, issue 10) are the
node processes ``python -m`` would start: their own session, environment, domain and log,
real DDS, the same exit codes, and stopped by the kernel when their zygote dies (and when
the zygote's starter dies: test_faults_processes.py)."""

import os
import signal
import time

import psutil
import pytest
from diagnostic_msgs.msg import DiagnosticArray

from dwmr_stsmc.ros.probe import Probe
from dwmr_stsmc.ros.process.procs import NodeGroup, NodeProcessError, Zygote
from dwmr_stsmc.ros.process.rosenv import claim_domain_id, release_domain_id
from dwmr_stsmc.ros.wire import adapters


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
