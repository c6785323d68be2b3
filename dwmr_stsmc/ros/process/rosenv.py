"""Keep DDS on this machine: the environment every rclpy process of this package runs in.

Every process that starts rclpy (tests, CI, benchmarks, ``dwmr experiment``) gets
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a ``ROS_DOMAIN_ID`` of its own, so runs
in parallel never see each other and nothing leaves loopback. Imports no ROS.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
import threading
from pathlib import Path

# Fast DDS maps domain ids to UDP ports; 1..101 are safe on Linux. 0 is left to users.
DOMAIN_IDS = range(1, 102)
_LOCK_DIR = Path(tempfile.gettempdir()) / "dwmr_stsmc_domains"
_held: dict[int, object] = {}
_HELD_LOCK = threading.Lock()


def claim_domain_id() -> int:
    """Claim a domain id no other process of this package holds (a lock file per id).

    The lock lives as long as this process (or until :func:`release_domain_id`).
    """
    _LOCK_DIR.mkdir(parents=True, exist_ok=True)
    start = os.getpid() % len(DOMAIN_IDS)
    with _HELD_LOCK:   # threads of one process (dwmr experiment --jobs)
        return _claim_from(start)


def _claim_from(start: int) -> int:
    for i in range(len(DOMAIN_IDS)):
        domain = DOMAIN_IDS[(start + i) % len(DOMAIN_IDS)]
        if domain in _held:
            continue
        handle = open(_LOCK_DIR / f"{domain}.lock", "w")  # noqa: SIM115 - held open on purpose
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        _held[domain] = handle
        return domain
    raise RuntimeError("no free ROS_DOMAIN_ID in 1..101: too many runs in parallel")


def release_domain_id(domain: int) -> None:
    with _HELD_LOCK:
        handle = _held.pop(domain, None)
    if handle is not None:
        handle.close()


# Faster DDS discovery for the processes this package starts (see the file's comment).
DISCOVERY_PROFILE = Path(__file__).resolve().parent / "fastdds_discovery.xml"
PROFILE_VARIABLES = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


def isolated_env(domain_id: int | None = None, base: dict | None = None) -> dict:
    """A copy of the environment with localhost-only discovery and its own domain id (and
    :data:`DISCOVERY_PROFILE`, unless the environment names a Fast DDS profile already)."""
    env = dict(os.environ if base is None else base)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(claim_domain_id() if domain_id is None else domain_id)
    if DISCOVERY_PROFILE.is_file() and not any(env.get(v) for v in PROFILE_VARIABLES):
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(DISCOVERY_PROFILE)
    env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    env["PYTHONUNBUFFERED"] = "1"
    return env


def use_discovery_profile() -> None:
    """Point this process's Fast DDS at :data:`DISCOVERY_PROFILE` (unless a profile is named
    already); it takes effect at the process's first DDS participant."""
    if DISCOVERY_PROFILE.is_file() and not any(os.environ.get(v) for v in PROFILE_VARIABLES):
        os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(DISCOVERY_PROFILE)


def isolate_this_process(domain_id: int | None = None) -> int:
    """Apply :func:`isolated_env` to ``os.environ`` (call before ``rclpy.init``)."""
    env = isolated_env(domain_id)
    for name in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID", *PROFILE_VARIABLES):
        if name in env:
            os.environ[name] = env[name]
    return int(env["ROS_DOMAIN_ID"])
