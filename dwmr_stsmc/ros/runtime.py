"""Running a node as a process: rclpy set-up, signals, a safe last word, clean exit.

rclpy's own SIGINT/SIGTERM handlers shut the context down at once, after which a node can
no longer publish: a controller could not send its final zero command. :func:`run_node`
therefore installs Python handlers that only ask the spin loop to stop; the node's
``on_shutdown(reason)`` then runs with the context still up (the controller publishes a
zero command and waits briefly for it to be delivered), and only then is everything
destroyed. A node that fails to configure logs one line and exits with status 2.
"""

from __future__ import annotations

import os
import signal
import sys

from dwmr_stsmc.core.errors import DwmrError

EXIT_CONFIG = 2
SPIN_TIMEOUT_S = 0.05  # how long a signal can wait for the spin loop to notice it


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


def run_node(factory, args: list[str] | None = None) -> int:
    """Create the node with ``factory()``, spin it on a SingleThreadedExecutor until
    SIGINT/SIGTERM or shutdown, call its ``on_shutdown(reason)``, destroy, return a status."""
    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=sys.argv if args is None else args,
               signal_handler_options=SignalHandlerOptions.NO)
    received: list[int] = []

    def on_signal(signum, _frame):
        received.append(signum)

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    node = None
    status = 0
    try:
        try:
            node = factory()
        except (DwmrError, ParameterException, ValueError, TypeError) as err:
            rclpy.logging.get_logger("dwmr_stsmc").fatal(f"cannot start: {err}")
            return EXIT_CONFIG
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        reason = "shutdown"
        try:
            while not received and rclpy.ok():
                executor.spin_once(timeout_sec=SPIN_TIMEOUT_S)
            if received:
                reason = signal.Signals(received[0]).name
        except (KeyboardInterrupt, ExternalShutdownException):
            reason = "interrupted"
        if rclpy.ok() and hasattr(node, "on_shutdown"):
            node.on_shutdown(reason)
        executor.remove_node(node)
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return status
