"""The nodes' executor (dwmr_stsmc.ros.process.executor.LeanExecutor): every kind of entity
the nodes use is served, in one process over DDS on loopback, and an entity added or
destroyed later is picked up."""

import time

import pytest
from geometry_msgs.msg import Twist
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_srvs.srv import Trigger

from dwmr_stsmc.ros.process.executor import LeanExecutor
from dwmr_stsmc.ros.process.rosenv import claim_domain_id, release_domain_id


@pytest.fixture
def rig():
    import rclpy
    from rclpy.context import Context

    domain = claim_domain_id()
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    node = Node("executor_test", context=context)
    executor = LeanExecutor(context=context)
    executor.add_node(node)
    yield node, executor
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown(context=context)
    release_domain_id(domain)


def spin_until(executor, predicate, timeout=10.0):
    deadline = time.monotonic() + timeout
    while not predicate() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    return predicate()


def test_subscriptions_with_and_without_message_info(rig):
    node, executor = rig
    plain, with_info = [], []
    node.create_subscription(Twist, "t", plain.append, 10)
    node.create_subscription(Twist, "t", lambda m, info: with_info.append(info), 10)
    pub = node.create_publisher(Twist, "t", 10)
    assert spin_until(executor, lambda: pub.get_subscription_count() == 2)
    for _ in range(5):
        pub.publish(Twist())
    assert spin_until(executor, lambda: len(plain) == 5 and len(with_info) == 5)
    assert "publication_sequence_number" in with_info[0]


def test_raw_subscription_gets_the_cdr_bytes(rig):
    node, executor = rig
    got = []
    node.create_subscription(Twist, "raw", got.append, 10, raw=True)
    pub = node.create_publisher(Twist, "raw", 10)
    assert spin_until(executor, lambda: pub.get_subscription_count() == 1)
    pub.publish(Twist())
    assert spin_until(executor, lambda: got) and isinstance(got[0], bytes)


def test_timers_fire_and_a_timer_made_in_a_callback_runs(rig):
    node, executor = rig
    ticks, later = [], []

    def tick():
        ticks.append(time.monotonic())
        if len(ticks) == 3:
            node.create_timer(0.01, lambda: later.append(1))

    timer = node.create_timer(0.01, tick)
    assert spin_until(executor, lambda: len(later) >= 2)
    node.destroy_timer(timer)
    count = len(ticks)
    spin_until(executor, lambda: False, 0.1)
    assert len(ticks) == count            # a destroyed timer does not fire again


def test_services_and_clients(rig):
    node, executor = rig

    def answer(request, response):
        response.success, response.message = True, "done"
        return response

    node.create_service(Trigger, "trigger", answer)
    client = node.create_client(Trigger, "trigger")
    assert spin_until(executor, client.service_is_ready)
    future = client.call_async(Trigger.Request())
    assert spin_until(executor, future.done)
    assert future.result().message == "done"


def test_async_callbacks_and_tasks(rig):
    node, executor = rig
    done = []

    async def later():
        done.append("task")

    async def on_timer():
        done.append("async timer")

    executor.create_task(later)
    timer = node.create_timer(0.01, on_timer)
    assert spin_until(executor, lambda: "task" in done and "async timer" in done)
    node.destroy_timer(timer)


def test_parameter_services_of_the_node(rig):
    """The parameter services (what ``ros2 param set`` calls) go through the executor."""
    node, executor = rig
    node.declare_parameter("k1", 1.0)
    node.add_on_set_parameters_callback(lambda ps: SetParametersResult(successful=True))
    from rclpy.parameter_client import AsyncParameterClient

    client = AsyncParameterClient(node, node.get_name())
    assert spin_until(executor, client.services_are_ready)
    future = client.set_parameters([Parameter("k1", value=2.5)])
    assert spin_until(executor, future.done) and future.result().results[0].successful
    assert node.get_parameter("k1").value == 2.5


def test_qos_events_reach_their_handlers(rig):
    """An incompatible QoS pair (a waitable event) is handled: rclpy counts it."""
    from rclpy.event_handler import SubscriptionEventCallbacks

    node, executor = rig
    events = []
    callbacks = SubscriptionEventCallbacks(incompatible_qos=events.append)
    node.create_subscription(Twist, "qos", lambda m: None,
                             QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE),
                             event_callbacks=callbacks)
    node.create_publisher(Twist, "qos", QoSProfile(depth=1,
                                                   reliability=ReliabilityPolicy.BEST_EFFORT))
    assert spin_until(executor, lambda: events)
    assert events[0].total_count >= 1


def test_a_qos_event_wakes_a_wait_without_timeout(rig):
    """QoS events join a wait only every EVENT_POLL_NS: a wait that leaves them out must still
    end in time to serve them, even when it was asked to block for ever."""
    import threading

    from rclpy.event_handler import PublisherEventCallbacks

    node, executor = rig
    matched = []
    node.create_publisher(Twist, "matched", 10,
                          event_callbacks=PublisherEventCallbacks(matched=matched.append))
    executor.spin_once(timeout_sec=0.0)        # the events are in this wait, not the next
    node.create_subscription(Twist, "matched", lambda m: None, 10)

    def spin():
        while not matched:
            executor.spin_once(timeout_sec=None)
    spinner = threading.Thread(target=spin, daemon=True)
    started = time.monotonic()
    spinner.start()
    spinner.join(10.0)
    assert matched and matched[0].current_count == 1, "the matched event was not served"
    print(f"matched event served {time.monotonic() - started:.3f} s after the subscription")


def test_a_timer_made_due_by_clock_runs_in_the_same_wait(rig):
    """In sim time a /clock message makes the node's timer due: it runs right after the
    clock's callback, in the same spin_once, not after another wait (lockstep's tick)."""
    from rosgraph_msgs.msg import Clock

    node, executor = rig
    sim = Node("sim_time_node", context=node.context,
               parameter_overrides=[Parameter("use_sim_time", value=True)])
    executor.add_node(sim)
    fired = []
    sim.create_timer(0.015, lambda: fired.append(sim.get_clock().now().nanoseconds))
    pub = node.create_publisher(Clock, "/clock", 10)
    assert spin_until(executor, lambda: pub.get_subscription_count() >= 1)
    for second in (1, 2, 3):
        msg = Clock()
        msg.clock.sec = second
        pub.publish(msg)
        before = len(fired)
        deadline = time.monotonic() + 10.0
        while sim.get_clock().now().nanoseconds < second * 10**9 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert sim.get_clock().now().nanoseconds == second * 10**9
        # the spin_once that moved the clock also ran the timer
        assert len(fired) == before + 1 and fired[-1] == second * 10**9, fired
    executor.remove_node(sim)
    sim.destroy_node()


def test_a_timer_that_wakes_early_runs_at_its_due_time_never_before(rig):
    """``wake_early_ns`` (the controller's tick): the wait ends early and the executor polls
    until the timer is due, so every call is at or after its due instant, none is missed."""
    from rclpy.clock import Clock, ClockType

    node, executor = rig
    steady = Clock(clock_type=ClockType.STEADY_TIME)
    late = []

    def tick():
        due = steady.now().nanoseconds + timer.time_until_next_call() - timer.timer_period_ns
        late.append(time.monotonic_ns() - due)

    timer = node.create_timer(0.01, tick, clock=steady)
    timer.wake_early_ns = 300_000
    started = time.monotonic()
    spin_until(executor, lambda: len(late) >= 50)
    elapsed = time.monotonic() - started
    late_us = sorted(x / 1e3 for x in late)
    print(f"50 ticks in {elapsed:.3f} s; lateness p50 {late_us[25]:.0f} us, "
          f"max {late_us[-1]:.0f} us")
    assert len(late) == 50 and min(late) >= 0
    assert elapsed < 0.5 + 0.25       # 50 ticks of 10 ms, none skipped for long


def test_work_before_due_runs_at_the_early_wake_ahead_of_the_call(rig):
    """``before_due`` (the controller's reference segment ahead of its tick) runs at the
    early wake of most calls, ahead of the call, and the call still comes when due."""
    from rclpy.clock import Clock, ClockType

    node, executor = rig
    steady = Clock(clock_type=ClockType.STEADY_TIME)
    events = []

    def tick():
        due = steady.now().nanoseconds + timer.time_until_next_call() - timer.timer_period_ns
        events.append(("tick", due, time.monotonic_ns()))

    timer = node.create_timer(0.01, tick, clock=steady)
    timer.wake_early_ns = 300_000
    timer.before_due = lambda: events.append(("before", None, time.monotonic_ns()))
    spin_until(executor, lambda: sum(e[0] == "tick" for e in events) >= 50)
    ticks = [e for e in events if e[0] == "tick"]
    befores, prepared = [], 0
    for kind, due, at in events:
        if kind == "before":
            befores.append(at)
            continue
        assert due <= at
        prepared += bool(befores)
        befores = []
    print(f"{prepared} of {len(ticks)} ticks prepared at the early wake")
    # The early work runs ahead of ticks (how many depends on the machine: a wait that
    # overran its early wake finds the tick already due and runs it without; 9-30 of 50
    # seen on a busy machine), and never after its tick (above).
    assert prepared >= 1


def test_a_timer_on_sim_time_that_asks_to_wake_early_does_not_spin(rig):
    """A timer on sim time is due when /clock says so: there is no instant to wake early for,
    and the executor must wait, not poll (no /clock here: nothing is due)."""
    node, executor = rig
    sim = Node("sim_time_idle", context=node.context,
               parameter_overrides=[Parameter("use_sim_time", value=True)])
    executor.add_node(sim)
    fired = []
    timer = sim.create_timer(0.015, lambda: fired.append(1))
    timer.wake_early_ns = 300_000
    cpu, wall = time.process_time(), time.monotonic()
    while time.monotonic() - wall < 0.5:
        executor.spin_once(timeout_sec=0.1)
    cpu = time.process_time() - cpu
    print(f"0.5 s of spinning used {cpu * 1e3:.1f} ms of CPU")
    assert not fired and cpu < 0.2
    executor.remove_node(sim)
    sim.destroy_node()


def test_a_callback_error_propagates(rig):
    node, executor = rig

    def fail():
        raise RuntimeError("from a callback")

    node.create_timer(0.01, fail)
    with pytest.raises(RuntimeError, match="from a callback"):
        spin_until(executor, lambda: False, 1.0)


@pytest.mark.parametrize("by", ["itself", "a subscription"])
def test_a_timer_destroyed_by_a_callback_is_not_touched_in_the_same_wait(rig, by):
    """A timer destroyed by a callback while a message and the timer were ready in the same
    wait (the reference node's scheduled publish, or a plan that unschedules it): the rest of
    that spin_once leaves the timer alone (it raised ``timer argument is null``)."""
    node, executor = rig
    calls = []
    sub_calls = []

    def once():
        calls.append(time.monotonic())
        if by == "itself":
            node.destroy_timer(timer)

    def on_message(_msg):
        sub_calls.append(1)
        if by == "a subscription" and timer in node.timers:
            node.destroy_timer(timer)

    node.create_subscription(Twist, "both", on_message, 10)
    pub = node.create_publisher(Twist, "both", 10)
    assert spin_until(executor, lambda: pub.get_subscription_count() == 1)
    timer = node.create_timer(0.01, once)
    pub.publish(Twist())
    time.sleep(0.05)        # the timer due and the message there: one wait returns both
    executor.spin_once(timeout_sec=0.05)
    spin_until(executor, lambda: False, 0.1)
    print(f"destroyed by {by}: timer called {len(calls)} time(s), message taken "
          f"{len(sub_calls)} time(s); the node keeps {len(list(node.timers))} timer(s)")
    assert sub_calls == [1] and timer not in node.timers
    assert len(calls) == 1
