"""Fixtures shared by the test files (the helpers behind them are in ``test/support``)."""

from __future__ import annotations

import signal

import pytest

from support.nodes import ros_runs
from support.scenarios import MID_RUN, record_and_signal


@pytest.fixture
def ros_run(tmp_path):
    """A :class:`support.nodes.RosRun` for the test: its own domain, nodes logging into
    ``tmp_path``, a probe; stopped at the end, the node logs printed."""
    with ros_runs(tmp_path) as run:
        yield run


@pytest.fixture(scope="session")
def killed_recording(tmp_path_factory):
    """The recorder SIGKILLed mid-run under load (:data:`support.scenarios.MID_RUN`), once for
    the session: copy its ``bag`` before changing it (:func:`support.scenarios.own_copy`)."""
    return record_and_signal(tmp_path_factory.mktemp("recorder_killed"), signal.SIGKILL,
                             **MID_RUN)
