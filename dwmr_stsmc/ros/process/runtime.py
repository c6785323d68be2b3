"""Running a node as a process: rclpy set-up, signals, a safe last word, clean exit.

rclpy's own SIGINT/SIGTERM handlers shut the context down at once, after which a node can
no longer publish: a controller could not send its final zero command. :func:`run_node`
therefore installs Python handlers that only ask the spin loop to stop; the node's
``on_shutdown(reason)`` then runs with the context still up (the controller publishes a
zero command and waits briefly for it to be delivered), every publisher waits (2 s at
most) until its reliable subscribers have everything (:func:`flush_publishers`: a
recorder that lags loses nothing), and only then is everything destroyed. A node that
fails to configure logs one line and exits with status 2: a params file that is missing or
not YAML (checked here before ``rclpy.init()``, which would raise a 16-line traceback), ROS
arguments rcl refuses, a parameter of the wrong type or out of its range, and with
``strict_parameters`` a parameter or params file that does not apply to the node
(:func:`dwmr_stsmc.ros.param_files.check_parameters`, which every node calls once it has
declared its parameters; run here for a node that did not). The line is logged under
the node's name (``[controller]: cannot start: params file x.yaml: no such file``).

Nodes spin on :class:`.executor.LeanExecutor` (``DWMR_EXECUTOR=rclpy``: rclpy's
SingleThreadedExecutor). With ``DWMR_PROFILE=DIR`` in the environment, the spin loop runs
under cProfile and its statistics are written to ``DIR/<node>.prof`` at exit (``python -m
pstats``), to see where a node's time goes.

A node may define ``after_spin_once()``, called after each turn of the spin loop (the
recorder pauses there to let messages queue into batches), and ``on_shutdown(reason)``
may return an exit status (the recorder's 1 when it could not finish its bag). An error
of this package (:class:`DwmrError`) raised by a callback ends the node with one line and
status 1, after ``on_shutdown``.
"""

from __future__ import annotations

import os
import re
import signal
import sys
import time

from dwmr_stsmc.core.errors import DwmrError

EXIT_CONFIG = 2
EXIT_FAILURE = 1
SPIN_TIMEOUT_S = 0.05  # how long a signal can wait for the spin loop to notice it


def node_label(argv: list[str]) -> str:
    """The node's name as a start-up error names it before the node exists: a
    ``__node:=NAME`` remap of the ROS arguments, else the executable's (``controller``
    for ``lib/dwmr_stsmc/controller`` and for ``python -m dwmr_stsmc.ros.nodes.controller``)."""
    for arg in argv:
        if arg.partition(":=")[0].rsplit(":", 1)[-1] == "__node" and ":=" in arg:
            return arg.partition(":=")[2]
    stem = os.path.basename(argv[0]) if argv else "node"
    stem = stem[:-3] if stem.endswith(".py") else stem
    return stem[:-5] if stem.endswith("_node") else stem


def _rcl_reason(err: Exception) -> str:
    """rcl's error text without its source locations, on one line."""
    text = " ".join(str(err).split())
    if type(err).__name__ == "UnknownROSArgsError":     # its text is the list of them
        return "unknown ROS argument(s): " + (", ".join(re.findall(r"'([^']*)'", text)) or text)
    text = re.sub(r",? at /\S+:\d+", "", text).removeprefix("failed to initialize rcl: ")
    m = re.match(r"Couldn't parse params file: '--params-file (.*?)'\. Error: ?(.*)$", text)
    if m:
        return f"params file {m.group(1)}: " + (m.group(2).rstrip(". ") or "rcl cannot read it "
                                                 "(a node name with a partial wildcard?)")
    return text


def set_realtime_priority(logger, priority: int) -> bool:
    """Run this process under SCHED_FIFO at ``priority`` (1-99), or back under the default
    scheduler for 0, as ros2_control's ``thread_priority`` does; False if not permitted."""
    policy = os.SCHED_FIFO if priority > 0 else os.SCHED_OTHER
    if priority <= 0 and os.sched_getscheduler(0) == os.SCHED_OTHER:
        return True
    try:
        os.sched_setscheduler(0, policy, os.sched_param(priority))
    except (OSError, AttributeError) as err:
        logger.warning(f"realtime_priority {priority} not granted ({err}): running under the "
                       "default scheduler")
        return False
    logger.info(f"running with SCHED_FIFO priority {priority}" if priority > 0
                else "running under the default scheduler")
    return True


PR_SET_TIMERSLACK = 29   # linux/prctl.h
PR_SET_PDEATHSIG = 1
PR_SET_NAME = 15
PARENT_PID_VARIABLE = "DWMR_PARENT_PID"   # set by ros/process/procs.py for the nodes it starts


def prctl(option: int, arg) -> bool:
    """Linux's ``prctl(option, arg)``; False where it failed or is unavailable."""
    try:
        import ctypes

        return ctypes.CDLL(None, use_errno=True).prctl(option, arg, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def tighten_timer_slack() -> bool:
    """Ask Linux for 1 ns of timer slack on this thread instead of the default 50 us: every
    timed wait of the executor (the 15 ms tick's deadline, a poll with timeout 0) otherwise
    overruns by up to 50 us, which is the whole p99 budget of the loop (a
    SCHED_FIFO thread has no slack anyway). Needs no privilege; False where unavailable."""
    return prctl(PR_SET_TIMERSLACK, 1)


def set_process_name(name: str) -> None:
    """This process's name as the kernel shows it (``/proc/<pid>/comm``, 15 bytes: ``top``,
    ``ps -e``, ``pgrep``); nothing where unavailable."""
    prctl(PR_SET_NAME, name.encode()[:15])


def stop_with_parent() -> None:
    """A node started by this package's tools (``DWMR_PARENT_PID`` in its environment) is
    sent SIGTERM when that process dies, however it dies: a SIGKILLed ``dwmr experiment``
    or test left its nodes running in their own sessions, on a domain its lock no longer
    held, publishing into the next run there. Linux only; nothing elsewhere, and nothing for
    a node started by ``ros2 run`` or launch."""
    expected = os.environ.get(PARENT_PID_VARIABLE)
    if not expected or not prctl(PR_SET_PDEATHSIG, signal.SIGTERM):
        return
    if str(os.getppid()) != expected:      # it died before the request: stop now
        os.kill(os.getpid(), signal.SIGTERM)


def make_executor():
    """The executor the nodes spin on: :class:`dwmr_stsmc.ros.process.executor.LeanExecutor`, or
    rclpy's ``SingleThreadedExecutor`` with ``DWMR_EXECUTOR=rclpy`` (to compare them)."""
    if os.environ.get("DWMR_EXECUTOR", "lean") == "rclpy":
        from rclpy.executors import SingleThreadedExecutor

        return SingleThreadedExecutor()
    from dwmr_stsmc.ros.process.executor import LeanExecutor

    return LeanExecutor()


def _profiler():
    """A running cProfile.Profile when ``DWMR_PROFILE`` names a folder, else None."""
    folder = os.environ.get("DWMR_PROFILE")
    if not folder:
        return None
    import cProfile

    os.makedirs(folder, exist_ok=True)
    profiler = cProfile.Profile()
    profiler.enable()
    return profiler


FLUSH_TIMEOUT_S = 2.0   # how long a stopping node waits for its messages to be delivered


def flush_publishers(node, timeout: float = FLUSH_TIMEOUT_S) -> bool:
    """Wait (``timeout`` s in all) until every reliable subscriber has acknowledged what
    ``node`` published, so that a recorder behind by a second still gets the last
    messages of a run (a publisher that exits takes its undelivered ones with it). True
    if all were acknowledged."""
    from rclpy.duration import Duration

    deadline = time.monotonic() + timeout
    acked = True
    for pub in list(node.publishers):
        left = deadline - time.monotonic()
        try:
            acked = pub.wait_for_all_acked(Duration(nanoseconds=int(max(left, 0.0) * 1e9))) \
                and acked
        except Exception:  # noqa: BLE001 - a publisher already destroyed has nothing to send
            continue
    return acked


def run_node(factory, args: list[str] | None = None) -> int:
    """Create the node with ``factory()``, spin it on a SingleThreadedExecutor until
    SIGINT/SIGTERM or shutdown, call its ``on_shutdown(reason)``, destroy, return a status."""
    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
    from rclpy.signals import SignalHandlerOptions

    from dwmr_stsmc.ros.param_files import (
        check_parameters,
        load_params_file,
        params_files,
        remember_command_line,
    )

    argv = list(sys.argv if args is None else args)
    remember_command_line(argv)
    label = node_label(argv)
    # rcl logs its own "Failed to parse global arguments" line before raising: quiet it
    # during rclpy.init(), so that the refusal is the one line below.
    quiet = rclpy.logging.LoggingSeverity.FATAL
    rcl_level = rclpy.logging.get_logger_level("rcl")
    try:
        for path in params_files(argv):
            load_params_file(path)
        rclpy.logging.set_logger_level("rcl", quiet)
        try:
            rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
        finally:
            if rclpy.logging.get_logger_level("rcl") == quiet:  # not set by --log-level
                rclpy.logging.set_logger_level("rcl", rcl_level)
    except DwmrError as err:
        rclpy.logging.get_logger(label).fatal(f"cannot start: {err}")
        return EXIT_CONFIG
    except (_rclpy.RCLError, _rclpy.UnknownROSArgsError) as err:
        rclpy.logging.get_logger(label).fatal(f"cannot start: {_rcl_reason(err)}")
        return EXIT_CONFIG
    received: list[int] = []

    def on_signal(signum, _frame):
        received.append(signum)

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    node = None
    status = 0
    try:
        try:
            node = factory()
            if not getattr(node, "_dwmr_parameters_checked", False):
                check_parameters(node, argv)
        except (DwmrError, ParameterException, ValueError, TypeError) as err:
            rclpy.logging.get_logger(label).fatal(f"cannot start: {err}")
            return EXIT_CONFIG
        executor = make_executor()
        executor.add_node(node)
        tighten_timer_slack()
        stop_with_parent()
        after_spin = getattr(node, "after_spin_once", None)
        reason = "shutdown"
        profiler = _profiler()
        try:
            while not received and rclpy.ok():
                executor.spin_once(timeout_sec=SPIN_TIMEOUT_S)
                if after_spin is not None:
                    after_spin()
            if received:
                reason = signal.Signals(received[0]).name
        except (KeyboardInterrupt, ExternalShutdownException):
            reason = "interrupted"
        except DwmrError as err:
            node.get_logger().fatal(f"stopped: {' '.join(str(err).split())}")
            reason, status = "error", EXIT_FAILURE
        finally:
            if profiler is not None:
                profiler.disable()
                profiler.dump_stats(os.path.join(os.environ["DWMR_PROFILE"],
                                                 f"{node.get_name()}.prof"))
        if rclpy.ok() and hasattr(node, "on_shutdown"):
            code = node.on_shutdown(reason)
            status = code if isinstance(code, int) and code else status
        if rclpy.ok():
            flush_publishers(node)
        executor.remove_node(node)
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return status
