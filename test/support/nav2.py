"""nav2 for the tests: nav2_msgs and tf2_msgs (the test interface packages built by
scripts/build-test-interfaces into one prefix: what makes one importable makes both), and a
plan as nav2's planner gives it (:func:`plan_msg`).

:func:`require_nav2_msgs` makes ``from nav2_msgs.action import FollowPath`` work in this
process and in the node processes it starts, or skips the test; :func:`provide_nav2_msgs`
does the same for a fixture whose tests do not all need it, and says why it could not. A
real nav2_msgs (ROS from apt) is used as it is. Otherwise the built prefix is found by
``DWMR_TEST_INTERFACES`` or at ``build/test_interfaces/install``; the test is skipped only
when it is absent and not in CI: with ``CI=true`` (``.ci/run`` builds it before the tests) a
missing build fails.

The generated Python extensions link the package's C libraries by name, which the dynamic
loader looks up in ``LD_LIBRARY_PATH`` as it was when the process started: this process
loads them by path first (ctypes, ``RTLD_GLOBAL``), and the node processes get the three
variables (PYTHONPATH, LD_LIBRARY_PATH, AMENT_PREFIX_PATH) in their environment.
"""

from __future__ import annotations

import ctypes
import importlib
import math
import os
import sys
from pathlib import Path

import numpy as np
import pytest

from .paths import ROOT

PREFIX_ENV = "DWMR_TEST_INTERFACES"
DEFAULT_PREFIX = ROOT / "build" / "test_interfaces" / "install"
BUILD_HINT = "run scripts/build-test-interfaces (.ci/run does, before the tests)"


def _prepend(name: str, value: str) -> None:
    parts = [p for p in os.environ.get(name, "").split(os.pathsep) if p]
    if value not in parts:
        os.environ[name] = os.pathsep.join([value, *parts])


def _preload(lib_dir: Path) -> None:
    """Load the package's C libraries by path, retrying until their dependencies are in."""
    pending = sorted([*lib_dir.glob("libnav2_msgs__*.so"), *lib_dir.glob("libtf2_msgs__*.so")])
    while pending:
        failed = []
        for lib in pending:
            try:
                ctypes.CDLL(str(lib), mode=ctypes.RTLD_GLOBAL)
            except OSError:
                failed.append(lib)
        if len(failed) == len(pending):
            raise OSError(f"cannot load {', '.join(p.name for p in failed)}")
        pending = failed


def provide_nav2_msgs() -> str | None:
    """Make nav2_msgs importable here and in child processes if it can be (see the module
    docstring): ``None`` when it is, or why it is not (for a test that can do without)."""
    prefix = Path(os.environ.get(PREFIX_ENV, DEFAULT_PREFIX))
    if not (prefix / ".dwmr-built").is_file():
        try:
            importlib.import_module("nav2_msgs.action")
            return None
        except ImportError:
            return (f"nav2_msgs is not importable and the test build {prefix} is absent: "
                    f"{BUILD_HINT}")
    site = next((prefix / "lib").glob("python3*/site-packages"))
    _preload(prefix / "lib")
    if str(site) not in sys.path:
        sys.path.insert(0, str(site))
    _prepend("PYTHONPATH", str(site))
    _prepend("LD_LIBRARY_PATH", str(prefix / "lib"))
    _prepend("AMENT_PREFIX_PATH", str(prefix))
    importlib.invalidate_caches()
    importlib.import_module("nav2_msgs.action")
    return None


def skip_without_nav2_msgs(missing: str | None) -> None:
    """Skip a test that needs nav2_msgs when ``missing`` says why it is absent (in CI, fail)."""
    if missing is None:
        return
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(missing)
    pytest.skip(missing)


def require_nav2_msgs() -> None:
    """nav2_msgs importable here and in child processes, or the test skipped (in CI, failed)."""
    skip_without_nav2_msgs(provide_nav2_msgs())


def plan_msg(points, *, frame="odom", final_yaw=None):
    """An untimed Path (zero stamps) through ``points``, as a planner gives it: identity
    orientations but the last, the goal's (``final_yaw``; default: the path's own end
    heading, so the robot does not turn at the end)."""
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Path as PathMsg

    from dwmr_stsmc.core.timeparam import time_parameterise

    msg = PathMsg()
    msg.header.frame_id = frame
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if final_yaw is None and len(pts) >= 2 and np.all(np.isfinite(pts)):
        try:
            final_yaw = time_parameterise(pts).last_pose.theta
        except Exception:   # noqa: BLE001 - a path the node is to refuse
            final_yaw = 0.0
    for i, (x, y) in enumerate(pts.tolist()):
        pose = PoseStamped()
        pose.header.frame_id = frame
        pose.pose.position.x, pose.pose.position.y = x, y
        yaw = float(final_yaw or 0.0) if i == len(pts) - 1 else 0.0
        pose.pose.orientation.z, pose.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
        msg.poses.append(pose)
    return msg
