"""Fixtures shared by the test files (the helpers behind them are in ``test/support``,
imported when a test asks for the fixture: the core's tests import no ROS).
"""

from __future__ import annotations

import os
import signal
import sys

import pytest


def pytest_configure(config):
    """Every DDS participant of the test process (a probe, the executor tests' node) and of
    what it starts keeps to this machine, however pytest was started (``scripts/test``
    says so too; the nodes get it from :func:`dwmr_stsmc.ros.process.rosenv.isolated_env`)."""
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"


# Tests of real processes (nodes over DDS, `dwmr` runs): a failure is run once more. They
# share a machine with whatever else runs on it, and a process starved at the wrong moment
# can miss a bound that holds for the system under test; the run's summary counts each
# rerun ("rerun"), and a test that fails twice fails the suite. The core's, the bag layer's
# and the layout's tests are not rerun: nothing outside them can make them fail.
RERUN_PREFIXES = ("test_ros_", "test_faults_", "test_cli_", "test_analysis_")


def pytest_collection_modifyitems(config, items):
    if not config.pluginmanager.hasplugin("rerunfailures"):
        return
    for item in items:
        if item.module.__name__.startswith(RERUN_PREFIXES):
            item.add_marker(pytest.mark.flaky(reruns=1))


_EXIT_STATUS = []


def pytest_sessionfinish(session, exitstatus):
    _EXIT_STATUS.append(int(exitstatus))


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config):
    """A probe whose close was left behind (a deadlock inside Fast DDS, see
    ``dwmr_stsmc.ros.probe.Probe.close``) would hold this process's exit for ever: once
    pytest has reported, the process then ends at once with pytest's exit status."""
    probe = sys.modules.get("dwmr_stsmc.ros.probe")
    if probe is not None and probe.ABANDONED and _EXIT_STATUS:
        print(f"conftest: {len(probe.ABANDONED)} probe close(s) left behind in Fast DDS: "
              "ending without waiting on them", file=sys.stderr)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(_EXIT_STATUS[0])


@pytest.fixture
def ros_run(tmp_path):
    """A :class:`support.nodes.RosRun` for the test: its own domain, nodes logging into
    ``tmp_path``, a probe; stopped at the end, the node logs printed."""
    from support.nodes import ros_runs

    with ros_runs(tmp_path) as run:
        yield run


@pytest.fixture(scope="module")
def isolated_process():
    """This process's own environment isolated (localhost discovery, a domain id of its own,
    kept to the end of the session) for the module's tools that run in it: ``dwmr
    experiment``, ``play``, ``replay --node`` called as functions."""
    from dwmr_stsmc.ros.process.rosenv import isolate_this_process

    isolate_this_process()


@pytest.fixture(scope="session")
def killed_recording(tmp_path_factory):
    """The recorder SIGKILLed mid-run under load (:data:`support.scenarios.MID_RUN`), once for
    the session: copy its ``bag`` before changing it (:func:`support.scenarios.own_copy`)."""
    from support.scenarios import MID_RUN, record_and_signal

    return record_and_signal(tmp_path_factory.mktemp("recorder_killed"), signal.SIGKILL,
                             **MID_RUN)
