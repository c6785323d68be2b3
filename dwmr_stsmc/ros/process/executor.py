"""A single-threaded executor that keeps its wait set: the nodes' spin loop at DDS speed.

rclpy's ``SingleThreadedExecutor`` rebuilds its wait set for every callback it runs: it
walks every node's entities through generators, enters each handle's context, allocates a
new ``WaitSet``, and hands over one callback per ``spin_once``. With the parameter
services, the QoS event handlers and the time source, a node here has twenty-odd entities,
and that bookkeeping -- not DDS -- was most of a lockstep tick (about 1.8 ms of a 3.6 ms
tick under cProfile). :class:`LeanExecutor` keeps one wait set per set of
entities (rebuilt only when a node gains or loses one), waits once, and runs every ready
callback of that wait in the order rclpy would pick them (timers, subscriptions, guard
conditions, clients, services, then waitables such as action servers and QoS events; the
QoS events join a wait at most every :data:`EVENT_POLL_NS`).

Same contract as the standard executor for what this package's nodes use: plain and
``async`` callbacks (the latter become tasks), services and clients (futures), guard
conditions, waitables (action servers, QoS events), ``create_task`` tasks, ``wake()``,
``shutdown()``; an exception raised by a callback propagates out of :meth:`spin_once`.
Callback groups are ignored: one thread runs every callback, so none can overlap. rclpy's
EventsExecutor is not an alternative here (in the Jazzy wheels from PyPI its timers never
fire, and it ignores SIGTERM).
"""

from __future__ import annotations

import inspect
import time

from rclpy.event_handler import EventHandler
from rclpy.executors import Executor, ExternalShutdownException, ShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.utilities import timeout_sec_to_nsec


def _is_async(callback) -> bool:
    return inspect.iscoroutinefunction(callback)


# QoS events (matched, incompatible QoS or type: two or three for every publisher and
# subscription, twenty-odd a node) join a wait at most this often, not every time: adding
# and checking them each wait was a tenth of a lockstep node's CPU. An event
# stays pending until taken, so none is lost; it is served up to this much later.
EVENT_POLL_NS = 50_000_000
# A timer may ask to be run on time (``timer.wake_early_ns = N``, the controller's tick):
# the wait then ends N ns before it is due and the executor polls the timer until it is.
# Waking from a timed wait costs 0.1 ms at the median and 0.35 ms at p99 on these 2-core
# machines under the default scheduler, most of the tick-to-publish budget; the
# poll costs N ns of CPU per period. Only timers on a clock that runs by itself (steady,
# system, ROS time without /clock): a timer on sim time is due when /clock says so.
# ``timer.before_due`` (optional, no arguments) runs at that early wake, before the poll
# (again if a wait ends long before its time): work of the callback that can be done ahead
# of its instant (the controller's reference segment), which also brings the callback's
# code and data back into the caches: 0.3 ms after a 15 ms sleep, 0.04 ms warm.
MAX_WAKE_EARLY_NS = 1_000_000


class LeanExecutor(Executor):
    """See the module docstring."""

    def __init__(self, *, context=None) -> None:
        super().__init__(context=context)
        self._key = None
        self._wait_set = None
        self._events_at = 0

    # --- the entities, cached -----------------------------------------------------------
    def _snapshot(self):
        nodes = self.get_nodes()
        return tuple((node, tuple(node._subscriptions), tuple(node._timers),
                      tuple(node._clients), tuple(node._services), tuple(node._guards),
                      tuple(node.waitables)) for node in nodes)

    def _prepare(self):
        key = self._snapshot()
        if key == self._key:
            return self._wait_set
        self._key = key
        self._subs = [s for k in key for s in k[1]]
        self._timers = [t for k in key for t in k[2]]
        self._clients = [c for k in key for c in k[3]]
        self._services = [s for k in key for s in k[4]]
        self._guards = [g for k in key for g in k[5]] + [self._guard, self._sigint_gc]
        waitables = [w for k in key for w in k[6]]
        self._events = [w for w in waitables if isinstance(w, EventHandler)]
        self._waitables = [w for w in waitables if not isinstance(w, EventHandler)]
        counts = [len(self._subs), len(self._guards), len(self._timers), len(self._clients),
                  len(self._services), 0]
        for waitable in waitables:
            n = waitable.get_num_entities()
            for i, extra in enumerate((n.num_subscriptions, n.num_guard_conditions,
                                       n.num_timers, n.num_clients, n.num_services,
                                       n.num_events)):
                counts[i] += extra
        self._wait_set = _rclpy.WaitSet(*counts, self._context.handle)
        self._async = {id(e): _is_async(e.callback)
                       for e in (*self._subs, *self._timers, *self._services)}
        self._early = [t for t in self._timers
                       if 0 < getattr(t, "wake_early_ns", 0) <= MAX_WAKE_EARLY_NS]
        return self._wait_set

    def _early_timer(self):
        """(the timer to poll for, ns until its early wake) of the soonest timer that asked
        to be run on time and runs on a clock of its own; None if there is none."""
        best = None
        for timer in self._early:
            if getattr(timer.clock, "ros_time_is_active", False) or timer.is_canceled():
                continue
            left = timer.time_until_next_call()
            if left is not None and (best is None or left - timer.wake_early_ns < best[1]):
                best = (timer, left - timer.wake_early_ns)
        return best

    # --- one wait, every ready callback ---------------------------------------------------
    def spin_once(self, timeout_sec: float | None = None) -> None:
        if self._is_shutdown:
            return
        self._run_tasks()
        wait_set = self._prepare()
        wait_set.clear_entities()
        for sub in self._subs:
            wait_set.add_subscription(sub.handle)
        for timer in self._timers:
            wait_set.add_timer(timer.handle)
        for client in self._clients:
            wait_set.add_client(client.handle)
        for service in self._services:
            wait_set.add_service(service.handle)
        for guard in self._guards:
            wait_set.add_guard_condition(guard.handle)
        for waitable in self._waitables:
            waitable.add_to_wait_set(wait_set)
        timeout_ns = timeout_sec_to_nsec(timeout_sec)
        now_ns = time.monotonic_ns()
        events = self._events if now_ns - self._events_at >= EVENT_POLL_NS else ()
        if events:
            self._events_at = now_ns
            for event in events:
                event.add_to_wait_set(wait_set)
        elif self._events:      # wake in time to add them
            left = self._events_at + EVENT_POLL_NS - now_ns
            timeout_ns = left if timeout_ns < 0 else min(timeout_ns, left)
        early = self._early_timer() if self._early else None
        if early is not None:
            left = max(early[1], 0)
            timeout_ns = left if timeout_ns < 0 else min(timeout_ns, left)
        wait_set.wait(timeout_ns)
        if self._is_shutdown:
            raise ShutdownException()
        if not self._context.ok():
            raise ExternalShutdownException()
        timers = wait_set.get_ready_entities("timer")
        subs = wait_set.get_ready_entities("subscription")
        guards = wait_set.get_ready_entities("guard_condition")
        clients = wait_set.get_ready_entities("client")
        services = wait_set.get_ready_entities("service")
        waitables = [w for w in self._waitables if w.is_ready(wait_set)]
        waitables += [e for e in events if e.is_ready(wait_set)]
        if early is not None and not (timers or subs or guards or clients or services
                                      or waitables):
            before_due = getattr(early[0], "before_due", None)
            if before_due is not None and not early[0].handle.is_timer_ready():
                before_due()
            self._poll_until_due(early[0])
            timers = (early[0].handle.pointer,)
        if timers:
            self._run_due_timers(timers)
        if subs:
            for sub in self._subs:
                if sub.handle.pointer in subs:
                    taken = sub.handle.take_message(sub.msg_type, sub.raw)
                    if taken is not None:
                        args = taken if sub._callback_type is \
                            sub.CallbackType.WithMessageInfo else taken[:1]
                        self._call(sub, sub.callback, *args)
            # A /clock message (the time source's subscription) may have made a timer on ROS
            # time due: run it now rather than after one more wait -- in lockstep that wait
            # was on every tick's critical path, between /clock and the controller's tick.
            self._run_due_timers()
        if guards:
            for guard in self._guards:
                if guard.handle.pointer in guards and guard.callback is not None:
                    guard.callback()
        if clients:
            for client in self._clients:
                if client.handle.pointer in clients:
                    header, response = client.handle.take_response(client.srv_type.Response)
                    if header is None:
                        continue
                    try:
                        future = client.get_pending_request(header.request_id.sequence_number)
                    except KeyError:
                        continue           # the request was cancelled
                    future._set_executor(self)
                    future.set_result(response)
        if services:
            for service in self._services:
                if service.handle.pointer in services:
                    self._serve(service)
        for waitable in waitables:
            handler = self._make_handler(waitable, None, self._take_waitable)
            handler()
            if handler.exception() is not None:
                raise handler.exception()
        self._run_tasks()

    @staticmethod
    def _poll_until_due(timer) -> None:
        """Poll ``timer`` until it is due: its early wake came with nothing else to do."""
        deadline = time.monotonic_ns() + 2 * timer.wake_early_ns   # a clock that stepped back
        while not timer.handle.is_timer_ready() and time.monotonic_ns() < deadline:
            pass

    def _run_due_timers(self, ready=None) -> None:
        """Call every timer that is due (among the ``ready`` pointers of a wait, if given).

        A timer a callback of this wait destroyed is still in the cached list; its handle's
        pointer is then 0, and rcl refuses to look at it."""
        for timer in self._timers:
            pointer = timer.handle.pointer
            if pointer and (ready is None or pointer in ready) and timer.handle.is_timer_ready():
                timer.handle.call_timer()
                self._call(timer, timer.callback)

    def _call(self, entity, callback, *args) -> None:
        if self._async[id(entity)]:
            self.create_task(callback, *args)
        else:
            callback(*args)

    def _serve(self, service) -> None:
        request, header = service.handle.service_take_request(service.srv_type.Request)
        if header is None:
            return
        if self._async[id(service)]:
            async def respond():
                response = await service.callback(request, service.srv_type.Response())
                service.send_response(response, header)
            self.create_task(respond)
        else:
            service.send_response(service.callback(request, service.srv_type.Response()),
                                  header)

    def _run_tasks(self) -> None:
        """Advance the tasks in progress (``create_task``, async callbacks, actions)."""
        with self._tasks_lock:
            tasks = list(self._tasks)
        if not tasks:
            return
        for task, _entity, _node in tasks:
            if not task.executing() and not task.done():
                task()
                if task.exception() is not None:
                    raise task.exception()
        with self._tasks_lock:
            self._tasks = [t for t in self._tasks if not t[0].done()]


DRAIN_LIMIT = 1000


def drain(subscription, callback) -> int:
    """Run ``callback(msg, info)`` on every message already queued for ``subscription``;
    their number.

    The executor takes one message per subscription per wait and serves timers first,
    so a tick could otherwise act on the first of several odometry samples that arrived
    together (three per control period at 5 ms odometry). Mirrors the executor's
    ``_take_subscription``.
    """
    for count in range(DRAIN_LIMIT):
        with subscription.handle:
            taken = subscription.handle.take_message(subscription.msg_type, subscription.raw)
        if taken is None:
            return count
        callback(*taken)
    return DRAIN_LIMIT
