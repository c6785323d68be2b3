"""An rclpy node inside a test or tool process, on a context of its own in a given domain.

Collects messages (deserialized or raw CDR with their reception time), publishes, spins
until a condition holds, and sets or gets the parameters of other nodes through their
parameter services. Pair it with :class:`.process.procs.NodeGroup` on the same domain id.
Call :func:`.process.rosenv.isolate_this_process` (or rely on :class:`Probe`, which sets
localhost discovery) before creating one.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass, field

import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import QoSProfile
from rclpy.signals import SignalHandlerOptions

from dwmr_stsmc.core.errors import DwmrError
from dwmr_stsmc.ros.process.executor import LeanExecutor
from dwmr_stsmc.ros.process.rosenv import use_discovery_profile

# s a probe's close may take before it is left behind (see Probe.close); a healthy close of a
# probe takes milliseconds.
CLOSE_TIMEOUT_S = 10.0
# The names of the probes whose close did not end: their process must not wait on them.
ABANDONED: list[str] = []


class ProbeError(DwmrError, RuntimeError):
    """A remote call of the probe failed or timed out."""


@dataclass
class Inbox:
    """Messages of one subscription: ``items`` of ``(received_ns, message_or_bytes)``."""

    topic: str
    items: list = field(default_factory=list)

    @property
    def messages(self) -> list:
        return [m for _, m in self.items]

    def __len__(self) -> int:
        return len(self.items)

    @property
    def last(self):
        return self.items[-1][1] if self.items else None


class Probe:
    """See the module docstring. Use as a context manager or call :meth:`close`."""

    def __init__(self, domain_id: int, *, name: str = "probe", use_sim_time: bool = False) -> None:
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        use_discovery_profile()     # the same discovery settings as the nodes it talks to
        self.domain_id = domain_id
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        overrides = [Parameter("use_sim_time", value=True)] if use_sim_time else []
        self.node = Node(name, context=self.context, parameter_overrides=overrides,
                         start_parameter_services=False)
        # The nodes' executor: rclpy's rebuilds its wait set for every callback, and a probe
        # taking every message of a lockstep run (hundreds a second) fell seconds behind it
        # on a busy machine.
        self.executor = LeanExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._param_clients: dict[str, AsyncParameterClient] = {}
        self._clients: dict = {}

    # --- topics ---------------------------------------------------------------------
    def subscribe(self, topic: str, msg_type, qos: QoSProfile | int = 1000, *,
                  raw: bool = False) -> Inbox:
        inbox = Inbox(topic)
        clock = time.time_ns

        def callback(msg):
            inbox.items.append((clock(), msg))

        self.node.create_subscription(msg_type, topic, callback, qos, raw=raw)
        return inbox

    def publisher(self, topic: str, msg_type, qos: QoSProfile | int = 10):
        return self.node.create_publisher(msg_type, topic, qos)

    def count_publishers(self, topic: str) -> int:
        return self.node.count_publishers(topic)

    def count_subscribers(self, topic: str) -> int:
        return self.node.count_subscribers(topic)

    # --- spinning -------------------------------------------------------------------
    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=min(0.05, max(deadline - time.monotonic(), 0.0)))

    def spin_until(self, predicate, timeout: float, *, check=None) -> bool:
        """Spin until ``predicate()`` is true (True) or ``timeout`` s pass (False).

        ``check()`` runs every iteration and may raise (e.g. a node process died).
        """
        deadline = time.monotonic() + timeout
        while not predicate():
            if check is not None:
                check()
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.02)
        return True

    def _complete(self, future, timeout: float, what: str):
        return self._ask(lambda: future, timeout, what, attempts=1)

    def _ask(self, request, timeout: float, what: str, attempts: int = 3):
        """``_complete`` of an idempotent request (``request()`` makes its future), asked
        again when no answer comes within its share of ``timeout``: a service that answers
        before its response reaches the client's reader through discovery drops the answer
        ("failed to send response (timeout)" in its log), which a loaded machine makes likely."""
        for _ in range(attempts):
            future = request()
            if self.spin_until(future.done, timeout / attempts):
                if future.exception() is not None:
                    raise ProbeError(f"{what}: {future.exception()}")
                return future.result()
        raise ProbeError(f"{what}: no answer within {timeout} s"
                         + (f" ({attempts} requests)" if attempts > 1 else ""))

    # --- services -------------------------------------------------------------------
    def client(self, service: str, srv_type):
        """The client of ``service``, made once: make it early, and DDS discovers the
        service while other things happen (that took seconds on a loaded machine)."""
        client = self._clients.get(service)
        if client is None:
            client = self.node.create_client(srv_type, service)
            self._clients[service] = client
        return client

    def call(self, service: str, srv_type, request=None, timeout: float = 10.0):
        """Call ``service`` (e.g. ``/controller/reset``) and return its response."""
        client = self.client(service, srv_type)
        if not self.spin_until(client.service_is_ready, timeout):
            raise ProbeError(f"service {service} not available within {timeout} s")
        request = srv_type.Request() if request is None else request
        return self._complete(client.call_async(request), timeout, f"call {service}")

    # --- parameters of other nodes --------------------------------------------------
    def _client(self, node_name: str, timeout: float) -> AsyncParameterClient:
        client = self._param_clients.get(node_name)
        if client is None:
            client = AsyncParameterClient(self.node, node_name)
            self._param_clients[node_name] = client
        if not self.spin_until(client.services_are_ready, timeout):
            raise ProbeError(f"parameter services of {node_name} not available within {timeout} s")
        return client

    def set_parameters(self, node_name: str, values: dict, timeout: float = 10.0, *,
                       atomic: bool = False) -> list:
        """Set parameters of ``node_name``: one by one, the ``SetParametersResult`` of each,
        or ``atomic`` (all or none), a list of the one result."""
        client = self._client(node_name, timeout)
        params = [Parameter(k, value=v) for k, v in values.items()]
        if atomic:
            response = self._complete(client.set_parameters_atomically(params), timeout,
                                      f"set parameters of {node_name}")
            return [response.result]
        response = self._complete(client.set_parameters(params), timeout,
                                  f"set parameters of {node_name}")
        return list(response.results)

    def get_parameters(self, node_name: str, names: list[str], timeout: float = 10.0) -> dict:
        client = self._client(node_name, timeout)
        response = self._ask(lambda: client.get_parameters(names), timeout,
                             f"get parameters of {node_name}")
        return {name: Parameter.from_parameter_msg(_named(name, value)).value
                for name, value in zip(names, response.values, strict=True)}

    def describe_parameters(self, node_name: str, names: list[str], timeout: float = 10.0) -> dict:
        client = self._client(node_name, timeout)
        response = self._ask(lambda: client.describe_parameters(names), timeout,
                             f"describe parameters of {node_name}")
        return {d.name: d for d in response.descriptors}

    # --- end ------------------------------------------------------------------------
    def close(self) -> None:
        """Destroy the node and its context, in a thread of its own for at most
        :data:`CLOSE_TIMEOUT_S`: Fast DDS 2.14 can deadlock when a participant deletes its
        writers while remote participants are leaving (its event thread and a receive thread
        wait on each other; seen when a run's nodes had just stopped). A close that does not
        end is left behind and counted in :data:`ABANDONED`, so that the tool's process can
        end without waiting on it (``dwmr_stsmc.cli.main``)."""
        def close_all() -> None:
            try:
                self.executor.shutdown(timeout_sec=1.0)
                self.node.destroy_node()
            finally:
                rclpy.try_shutdown(context=self.context)

        closer = threading.Thread(target=close_all, name="probe-close", daemon=True)
        closer.start()
        closer.join(CLOSE_TIMEOUT_S)
        if closer.is_alive():
            ABANDONED.append(self.node.get_name())

    def __enter__(self) -> "Probe":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _named(name: str, value):
    from rcl_interfaces.msg import Parameter as ParameterMsg

    return ParameterMsg(name=name, value=value)
