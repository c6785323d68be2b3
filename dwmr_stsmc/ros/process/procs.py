"""Node processes for tests and tools: start with parameters and remappings, wait until
ready, signal, stop, collect the log. Imports no ROS (the nodes run in child processes).

The one process helper of the package: the tests, ``dwmr experiment`` and ``dwmr bench``
start every node -- and the load publisher of :mod:`dwmr_stsmc.testing.load_publisher` --
through :class:`NodeProcess`. Every process runs in the isolated environment of
:mod:`.rosenv` (localhost discovery, a domain id of its own run). Output (stdout and
stderr, the ROS log lines) goes to a file that :meth:`NodeProcess.wait_for_log` polls, so a
chatty node can never block on a full pipe; :meth:`NodeProcess.log_lines` and
:meth:`NodeProcess.json_events` read it back. Parameters are passed in a YAML file (types
exactly as given: write ``1.0`` for a double), remappings as ``--ros-args -r``, program
arguments (``args``) before ``--ros-args``.

Typical use::

    with NodeGroup(log_dir, domain_id) as nodes:
        sim = nodes.start("simulator", params={"publish_clock": True})
        ctrl = nodes.start("controller", params={"use_sim_time": True})
        ctrl.wait_ready()
        ...
        ctrl.interrupt(); ctrl.wait(5.0)
    # leaving the block stops what still runs (SIGINT, then SIGTERM, then SIGKILL)
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import yaml

from dwmr_stsmc.core.errors import DwmrError
from dwmr_stsmc.ros.process.rosenv import isolated_env

# Executables of setup.py's entry points, as modules (runnable with ``python -m``).
NODE_MODULES = {
    "controller": "dwmr_stsmc.ros.nodes.controller",
    "simulator": "dwmr_stsmc.ros.nodes.simulator",
    "reference": "dwmr_stsmc.ros.nodes.reference",
    "recorder": "dwmr_stsmc.ros.nodes.recorder",
    # Not an entry point: the publisher of the recorder's tests and benchmark.
    "load_publisher": "dwmr_stsmc.testing.load_publisher",
    # Not an entry point: the bare-rclpy anchor of dwmr bench ros.
    "pingpong": "dwmr_stsmc.testing.pingpong",
    # Not an entry point: a collision monitor's effect on cmd_vel, for tests.
    "gate": "dwmr_stsmc.testing.gate",
}
READY_PATTERN = r"\]: ready\b"
STOP_SEQUENCE = ((signal.SIGINT, 5.0), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0))


class NodeProcessError(DwmrError, RuntimeError):
    """A node process did not start, did not become ready, or died."""


class Zygote:
    """A process that has imported the package's nodes and forks each node process of this
    one's requests (:mod:`dwmr_stsmc.ros.process.zygote`): a start without 0.4-0.6 s of imports.

    ``NodeGroup(..., zygote=z)`` starts its package nodes through it; their children are
    the zygote's, and :class:`ZygoteChild` gives :class:`NodeProcess` what it uses of a
    ``Popen``. Closing it (or this process ending) ends the zygote, and the kernel then
    sends its remaining children SIGTERM. Thread-safe (``dwmr experiment --jobs``).
    """

    def __init__(self, env: dict | None = None) -> None:
        self._proc = subprocess.Popen([sys.executable, "-m", "dwmr_stsmc.ros.process.zygote"],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                      env=dict(os.environ if env is None else env),
                                      start_new_session=True)
        self._lock = threading.Lock()                  # one request at a time
        self._changed = threading.Condition()
        self._replies: list[dict] = []
        self._exits: dict[int, int] = {}
        self._ended = False
        threading.Thread(target=self._read, name="zygote", daemon=True).start()

    def _read(self) -> None:
        for line in self._proc.stdout:
            message = json.loads(line)
            with self._changed:
                if "exit" in message:
                    self._exits[message["exit"]] = message["code"]
                else:
                    self._replies.append(message)
                self._changed.notify_all()
        with self._changed:
            self._ended = True
            self._changed.notify_all()

    def spawn(self, module: str, argv: list[str], env: dict, log: Path,
              timeout: float = 30.0) -> "ZygoteChild":
        request = json.dumps({"module": module, "argv": argv, "env": env, "log": str(log)})
        with self._lock:
            with self._changed:
                if self._ended:
                    raise NodeProcessError("the zygote has ended: cannot start a node")
            self._proc.stdin.write(request.encode() + b"\n")
            self._proc.stdin.flush()
            with self._changed:
                if not self._changed.wait_for(lambda: self._replies or self._ended, timeout):
                    raise NodeProcessError(f"the zygote did not start {module} in {timeout} s")
                if not self._replies:
                    raise NodeProcessError(f"the zygote ended before it started {module}")
                reply = self._replies.pop(0)
        if "error" in reply:
            raise NodeProcessError(f"the zygote could not start {module}: {reply['error']}")
        return ZygoteChild(self, reply["pid"])

    def exit_code(self, pid: int, timeout: float | None = 0.0) -> int | None:
        """The child's exit code once it has ended (waiting up to ``timeout``), else None."""
        def known():
            return pid in self._exits or (self._ended and not _exists(pid))

        with self._changed:
            if not known() and timeout != 0.0:
                self._changed.wait_for(known, timeout)
            if pid in self._exits:
                return self._exits[pid]
            # Its parent ended without a word on it: the kernel's SIGTERM ended it.
            return -signal.SIGTERM if known() else None

    def close(self) -> None:
        if self._proc.poll() is None:
            self._proc.stdin.close()
            try:
                self._proc.wait(5.0)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()

    def __enter__(self) -> "Zygote":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _exists(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class ZygoteChild:
    """What :class:`NodeProcess` uses of a ``Popen``, for a child of a :class:`Zygote`."""

    def __init__(self, zygote: Zygote, pid: int) -> None:
        self._zygote = zygote
        self.pid = pid

    @property
    def returncode(self) -> int | None:
        return self.poll()

    @property
    def orphaned(self) -> bool:
        """Whether its zygote ended first (its exit code is then the kernel's SIGTERM,
        assumed, not reported)."""
        return self._zygote.exit_code(self.pid) is not None and \
            self.pid not in self._zygote._exits

    def poll(self) -> int | None:
        return self._zygote.exit_code(self.pid)

    def wait(self, timeout: float | None = None) -> int:
        code = self._zygote.exit_code(self.pid, timeout)
        if code is None:
            raise subprocess.TimeoutExpired(f"pid {self.pid}", timeout)
        return code


class NodeProcess:
    """One node as a child process (see the module docstring)."""

    def __init__(self, executable: str, *, name: str | None = None, params: dict | None = None,
                 remaps: dict | None = None, env: dict | None = None,
                 log_dir: str | Path = ".", ros_args: list[str] | None = None,
                 log_level: str | None = None, args: list[str] | None = None,
                 zygote: Zygote | None = None) -> None:
        self.executable = executable
        self.zygote = zygote if executable in NODE_MODULES else None
        self.args = list(args or [])
        self.name = name or executable
        self.params = dict(params or {})
        self.remaps = dict(remaps or {})
        self.log_dir = Path(log_dir)
        self.env = dict(os.environ if env is None else env)
        self.env.setdefault("ROS_LOG_DIR", str(self.log_dir / "ros_log"))
        self.extra_ros_args = list(ros_args or [])
        self.log_level = log_level
        self.log_path = self.log_dir / f"{self.name}.log"
        self.params_path = self.log_dir / f"{self.name}.params.yaml"
        self.proc: subprocess.Popen | None = None
        self._log_file = None
        self.started_at = None

    # --- start ----------------------------------------------------------------------
    def command(self) -> list[str]:
        module = NODE_MODULES.get(self.executable)
        cmd = [sys.executable, "-m", module] if module else [self.executable]
        cmd += [*self.args, "--ros-args", "-r", f"__node:={self.name}"]
        if self.params:
            cmd += ["--params-file", str(self.params_path)]
        for src, dst in self.remaps.items():
            cmd += ["-r", f"{src}:={dst}"]
        if self.log_level:
            cmd += ["--log-level", self.log_level]
        return cmd + self.extra_ros_args

    def start(self) -> "NodeProcess":
        if self.proc is not None:
            raise NodeProcessError(f"{self.name} already started")
        self.log_dir.mkdir(parents=True, exist_ok=True)
        if self.params:
            self.params_path.write_text(
                yaml.safe_dump({self.name: {"ros__parameters": self.params}}, sort_keys=False))
        self._log_file = open(self.log_path, "wb")  # noqa: SIM115 - closed in wait()
        self.started_at = time.monotonic()
        # Its own session (a Ctrl-C at the terminal is the tool's to pass on, in order),
        # and stopped by the kernel should this process die first (runtime.stop_with_parent).
        # (The kernel watches the starting thread: start nodes from a thread that outlives
        # them, as dwmr experiment --jobs does from its pool's.)
        env = {**self.env, "DWMR_PARENT_PID": str(os.getpid())}
        if self.zygote is not None:     # the same command, forked from the zygote
            self.proc = self.zygote.spawn(NODE_MODULES[self.executable], self.command()[3:],
                                          env, self.log_path)
            return self
        self.proc = subprocess.Popen(self.command(), stdout=self._log_file,
                                     stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     env=env, start_new_session=True)
        return self

    # --- state ----------------------------------------------------------------------
    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    @property
    def returncode(self) -> int | None:
        return None if self.proc is None else self.proc.poll()

    def log_text(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except FileNotFoundError:
            return ""

    def log_lines(self) -> list[str]:
        return self.log_text().splitlines()

    def log_tail(self, lines: int = 30) -> str:
        return "\n".join(self.log_lines()[-lines:])

    def json_events(self) -> list[dict]:
        """The JSON objects the process printed, one a line (the load publisher's events)."""
        events = []
        for line in self.log_lines():
            if line.startswith("{"):
                try:
                    events.append(json.loads(line))
                except json.JSONDecodeError:
                    pass          # a line still being written
        return events

    # --- waiting --------------------------------------------------------------------
    def wait_for_log(self, pattern: str, timeout: float = 20.0, *, since: int = 0) -> re.Match:
        """Wait until a log line matches ``pattern`` (a regex) after offset ``since``."""
        regex = re.compile(pattern)
        deadline = time.monotonic() + timeout
        while True:
            text = self.log_text()
            match = regex.search(text, since)
            if match:
                return match
            if not self.running:
                match = regex.search(self.log_text(), since)   # written just before it exited
                if match:
                    return match
                raise NodeProcessError(f"{self.name} exited with {self.returncode} before "
                                       f"logging {pattern!r}:\n{self.log_tail()}")
            if time.monotonic() > deadline:
                raise NodeProcessError(f"{self.name} did not log {pattern!r} within "
                                       f"{timeout} s:\n{self.log_tail()}")
            time.sleep(0.02)

    def wait_ready(self, timeout: float = 30.0) -> "NodeProcess":
        """Wait for the node's ``ready`` log line (every node of this package logs one)."""
        self.wait_for_log(READY_PATTERN, timeout)
        return self

    def wait(self, timeout: float | None = None) -> int | None:
        """Wait for the process to exit; its return code, or None on timeout."""
        if self.proc is None:
            return None
        try:
            code = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            return None
        if self._log_file is not None:
            self._log_file.close()
            self._log_file = None
        return code

    # --- signals --------------------------------------------------------------------
    def send(self, sig: int) -> None:
        if self.running:
            try:
                os.kill(self.proc.pid, sig)
            except ProcessLookupError:
                pass

    def interrupt(self) -> None:
        self.send(signal.SIGINT)

    def terminate(self) -> None:
        self.send(signal.SIGTERM)

    def kill(self) -> None:
        self.send(signal.SIGKILL)

    def stop(self, sequence=STOP_SEQUENCE) -> int | None:
        """Stop gracefully: each ``(signal, grace s)`` of ``sequence`` in turn until the
        process exits (:func:`signal_then_kill` for one signal); its return code."""
        if self.proc is None:
            return None
        for sig, grace in sequence:
            if not self.running:
                break
            self.send(sig)
            if self.wait(grace) is not None:
                break
        code = self.wait(1.0)
        if self.running:  # pragma: no cover - SIGKILL failed
            raise NodeProcessError(f"{self.name} (pid {self.pid}) would not stop")
        return code

    def __enter__(self) -> "NodeProcess":
        return self if self.proc is not None else self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def signal_then_kill(sig: int, grace: float = 20.0) -> tuple:
    """A stop sequence for :meth:`NodeProcess.stop`: ``sig``, up to ``grace`` s, SIGKILL."""
    return ((sig, grace), (signal.SIGKILL, 3.0))


class NodeGroup:
    """Nodes of one run: one domain, one log directory, stopped together (the first last)."""

    def __init__(self, log_dir: str | Path, domain_id: int, *, env: dict | None = None,
                 zygote: Zygote | None = None) -> None:
        self.log_dir = Path(log_dir)
        self.domain_id = domain_id
        self.env = isolated_env(domain_id, base=env)
        self.zygote = zygote
        self.nodes: list[NodeProcess] = []

    def start(self, executable: str, *, name: str | None = None, params: dict | None = None,
              remaps: dict | None = None, **kwargs) -> NodeProcess:
        kwargs.setdefault("zygote", self.zygote)
        node = NodeProcess(executable, name=name, params=params, remaps=remaps, env=self.env,
                           log_dir=self.log_dir, **kwargs)
        self.nodes.append(node.start())
        return node

    def stop(self) -> dict[str, int | None]:
        """Stop every node: all but the first together (each signal of
        :data:`STOP_SEQUENCE` to those still running, then its grace for all of them at
        once), then the first (a recorder started first closes its bag after the others
        said their last word); their return codes."""
        later = list(reversed(self.nodes[1:]))
        for sig, grace in STOP_SEQUENCE:
            running = [n for n in later if n.running]
            if not running:
                break
            for node in running:
                node.send(sig)
            deadline = time.monotonic() + grace
            for node in running:
                node.wait(max(0.0, deadline - time.monotonic()))
        codes = {node.name: node.stop() for node in later}   # reaps; raises if one stays
        if self.nodes:
            codes[self.nodes[0].name] = self.nodes[0].stop()
        return codes

    def check_alive(self) -> None:
        for node in self.nodes:
            if node.proc is not None and not node.running:
                if getattr(node.proc, "orphaned", False):
                    raise NodeProcessError(f"{node.name} was stopped: the zygote its nodes "
                                           "are forked from (dwmr-zygote) ended")
                raise NodeProcessError(f"{node.name} exited with {node.returncode}:\n"
                                       f"{node.log_tail()}")

    def __enter__(self) -> "NodeGroup":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
