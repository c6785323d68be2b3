"""A process that has imported the package's nodes and forks a node process per request.

A node process started as ``python -m dwmr_stsmc.ros.<node>`` spends 0.5-0.8 s of CPU
before it does anything: the interpreter, then rclpy, numpy, the messages and the package
(0.4-0.6 s of CPU per node before its constructor). A
``dwmr experiment`` run starts four of them, on a machine that is already busy with the
other job's lockstep (a sixth of the demo's CPU). This process pays that once:
it imports everything, then forks one child per request, which sets its session, its
environment, its argv and its log, and runs the node's ``main()`` as the module would.
It never calls ``rclpy.init``: no DDS thread exists when it forks.

Protocol (:class:`dwmr_stsmc.ros.process.procs.Zygote` is the client): one JSON object a line on
stdin, ``{"module", "argv", "env", "log"}``; for each, one line on stdout, ``{"pid": n}``
or ``{"error": text}``; and for each child that ends, ``{"exit": pid, "code": c}`` (as
``Popen.returncode``: negative for a signal). It ends when stdin closes (its client ended
or let it go); its children are then sent SIGTERM by the kernel
(:func:`dwmr_stsmc.ros.process.runtime.stop_with_parent`: their parent is this process).
A child's command line stays the zygote's; its name (``/proc/<pid>/comm``: ``top``,
``ps -e``, ``pgrep controller``) is its node's.
"""

from __future__ import annotations

import gc
import importlib
import json
import os
import select
import signal
import sys

from dwmr_stsmc.ros.process.procs import NODE_MODULES
from dwmr_stsmc.ros.process.runtime import PARENT_PID_VARIABLE, node_label, set_process_name


def _send(message: dict) -> None:
    data = (json.dumps(message) + "\n").encode()
    while data:
        data = data[os.write(1, data):]


def _child(request: dict, modules: dict, wakeup: tuple[int, int]) -> None:
    """In the forked child: become the node process the request describes; never returns."""
    code = 1
    try:
        os.setsid()
        signal.set_wakeup_fd(-1)
        for sig in (signal.SIGCHLD, signal.SIGINT, signal.SIGTERM, signal.SIGPIPE):
            signal.signal(sig, signal.SIG_DFL)
        for fd in wakeup:
            os.close(fd)
        null = os.open(os.devnull, os.O_RDONLY)
        log = os.open(request["log"], os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        os.dup2(null, 0)
        os.dup2(log, 1)
        os.dup2(log, 2)
        os.close(null)
        os.close(log)
        os.environ.clear()
        os.environ.update(request["env"])
        os.environ[PARENT_PID_VARIABLE] = str(os.getppid())
        module = modules[request["module"]]
        sys.argv = [module.__file__, *request["argv"]]
        set_process_name(node_label(sys.argv))     # else every node would be "python"
        code = module.main()
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    except BaseException:  # noqa: BLE001 - a node's crash is its exit status, as in a process
        import traceback

        traceback.print_exc()
        code = 1
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        os._exit(code if isinstance(code, int) else 0)


def _reap() -> None:
    while True:
        try:
            pid, status = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return
        _send({"exit": pid, "code": os.waitstatus_to_exitcode(status)})


def serve() -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)    # the client stops its nodes in order
    set_process_name("dwmr-zygote")
    modules = {name: importlib.import_module(name) for name in NODE_MODULES.values()}
    # What exists now is never garbage: kept out of every child's collections, whose scans
    # would otherwise walk (and, copy-on-write, copy) the whole inherited heap.
    gc.collect()
    gc.freeze()
    wakeup = os.pipe()
    for fd in wakeup:
        os.set_blocking(fd, False)
    signal.set_wakeup_fd(wakeup[1])
    signal.signal(signal.SIGCHLD, lambda *_: None)
    pending = b""
    while True:
        try:
            ready, _, _ = select.select([0, wakeup[0]], [], [])
        except InterruptedError:
            continue
        if wakeup[0] in ready:
            try:
                while os.read(wakeup[0], 512):
                    pass
            except BlockingIOError:
                pass
            _reap()
        if 0 not in ready:
            continue
        chunk = os.read(0, 65536)
        if not chunk:
            return 0                     # the client is gone: so are we (and our children)
        pending += chunk
        while b"\n" in pending:
            line, pending = pending.split(b"\n", 1)
            try:
                request = json.loads(line)
                if request["module"] not in modules:
                    raise KeyError(f"not a node of this package: {request['module']}")
                pid = os.fork()
            except (ValueError, KeyError, OSError) as err:
                _send({"error": str(err)})
                continue
            if pid == 0:
                _child(request, modules, wakeup)
            _send({"pid": pid})


if __name__ == "__main__":
    sys.exit(serve())
