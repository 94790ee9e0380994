"""The LeanExecutor's throttled subscriptions, over real DDS: a publisher in another process,
the executor in this one.

A throttled subscription must get every message (nothing lost while it is not waited on),
in batches (not a wake-up per message), while the hot subscriptions of the same executor are
still served per message and the executor does not spin (rmw_fastrtps_cpp can return a
full wait at once with nothing ready: an executor that answered that with another full wait
spun at ~6000 wake-ups/s)."""
from __future__ import annotations

import sys
import time

import pytest

from ros_helpers import Processes, in_this_process, ros_env

pytestmark = [pytest.mark.ros, pytest.mark.timing]

MESSAGES = 300
RATE_HZ = 500.0
PERIOD_S = 0.05

PUBLISHER = f"""
import time, rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import UInt32
rclpy.init()
node = rclpy.create_node("throttle_publisher")
qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
hot, batched = (node.create_publisher(UInt32, topic, qos) for topic in ("/hot", "/batched"))
deadline = time.monotonic() + 30
while (hot.get_subscription_count() < 1 or batched.get_subscription_count() < 1) and time.monotonic() < deadline:
    time.sleep(0.05)
time.sleep(0.5)
for i in range({MESSAGES}):
    hot.publish(UInt32(data=i))
    batched.publish(UInt32(data=i))
    time.sleep({1.0 / RATE_HZ})
hot.wait_for_all_acked()
batched.wait_for_all_acked()
time.sleep(0.5)
"""


@pytest.fixture
def executor_env():
    """An rclpy context in this process, in the test's own domain."""
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    env = ros_env()
    with in_this_process(env):
        context = Context()
        rclpy.init(context=context, domain_id=int(env["ROS_DOMAIN_ID"]),
                   signal_handler_options=SignalHandlerOptions.NO)
        yield env, context
        rclpy.try_shutdown(context=context)


def test_a_throttled_subscription_gets_every_message_in_batches(executor_env, tmp_path):
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import UInt32

    from neural_block_control.nodes.executor import LeanExecutor

    env, context = executor_env
    node = rclpy.create_node("throttle_test", context=context, start_parameter_services=False)
    executor = LeanExecutor(context=context)
    executor.add_node(node)
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    hot: list[int] = []
    batched: list[int] = []
    batches: list[int] = []  # spin number of each batched message
    spins = [0]
    node.create_subscription(UInt32, "/hot", lambda m: hot.append(m.data), qos)
    throttled = node.create_subscription(UInt32, "/batched", lambda m: (batched.append(m.data),
                                                                        batches.append(spins[0])), qos)
    executor.throttle(throttled, PERIOD_S)
    procs = Processes(tmp_path)
    proc = procs.start([sys.executable, "-c", PUBLISHER], env, "throttle_publisher")
    try:
        deadline = time.monotonic() + 60
        while len(batched) < MESSAGES and time.monotonic() < deadline:
            executor.spin_once(0.05)
            spins[0] += 1
        started = spins[0]
        idle_start = time.monotonic()
        for _ in range(20):  # idle: no busy loop (each spin waits up to 50 ms)
            executor.spin_once(0.05)
        idle_s = time.monotonic() - idle_start
        assert proc.wait(timeout=30) == 0, procs.output(proc)
    finally:
        procs.stop_all()
        executor.shutdown(timeout_sec=0.5)
        node.destroy_node()
    assert batched == list(range(MESSAGES))  # nothing lost, in order
    assert hot == list(range(MESSAGES))
    publishing_s = MESSAGES / RATE_HZ
    assert len(set(batches)) <= publishing_s / PERIOD_S * 2 + 5, len(set(batches))
    # the hot subscription still woke the executor about once per message, not per batch;
    # and nothing else did: no spinning on waits that return with nothing ready
    assert MESSAGES * 0.5 <= started <= MESSAGES * 3, started
    assert idle_s >= 0.5, idle_s


def test_a_node_woken_only_by_a_timer_answers_a_call_in_its_next_wait(executor_env):
    """A bridge waiting for its controllers wakes on its 50 ms start timer only, never idle:
    the services are still waited on within FULL_WAIT_MAX_S, whatever the count of wake-ups.
    (Counting alone, every 20th wake-up, such a node answered each call a second late; here
    the count is set out of reach, so only the time bound can serve the call.)"""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_srvs.srv import Trigger

    from neural_block_control.nodes.executor import LeanExecutor

    _, context = executor_env
    node = rclpy.create_node("timer_woken", context=context, start_parameter_services=False)
    ticks = [0]
    node.create_timer(0.05, lambda: ticks.__setitem__(0, ticks[0] + 1))

    def answer(_request, response):
        response.success = True
        return response

    node.create_service(Trigger, "/timer_woken/call", answer)
    executor = LeanExecutor(context=context, poll_period=1_000_000)
    executor.add_node(node)
    client_node = rclpy.create_node("timer_woken_client", context=context, start_parameter_services=False)
    client = client_node.create_client(Trigger, "/timer_woken/call")
    clients = SingleThreadedExecutor(context=context)
    clients.add_node(client_node)
    try:
        deadline = time.monotonic() + 30
        while not client.service_is_ready() and time.monotonic() < deadline:
            executor.spin_once(1.0)
            clients.spin_once(0.0)
        assert client.service_is_ready()
        for _ in range(5):          # woken by the timer: not idle from here on
            executor.spin_once(1.0)
        future = client.call_async(Trigger.Request())
        time.sleep(0.3)             # the request is in the service's history before the next wait
        spins = 0
        while not future.done() and spins < 40:
            executor.spin_once(1.0)
            spins += 1
            clients.spin_once(0.05)
        assert future.done() and future.result().success, f"not answered in {spins} wake-ups ({ticks[0]} ticks)"
        assert spins <= 2, spins
    finally:
        clients.shutdown(timeout_sec=0.5)
        executor.shutdown(timeout_sec=0.5)
        client_node.destroy_node()
        node.destroy_node()


def test_a_loop_node_says_a_repeated_warning_once_a_period(executor_env):
    """LoopNode.log_due: the first of a kind goes out, the same kind again within the period
    does not, another kind does, and the kind goes out again once its period is over."""
    from neural_block_control.nodes.common import LoopNode

    _, context = executor_env
    node = LoopNode("log_due_test", context=context, start_parameter_services=False)
    try:
        assert node.log_due("gap", period_s=0.2)
        assert not node.log_due("gap", period_s=0.2)
        assert node.log_due(("refused", "jump"), period_s=0.2)
        assert not node.log_due(("refused", "jump"), period_s=0.2)
        time.sleep(0.25)
        assert node.log_due("gap", period_s=0.2)
    finally:
        node.destroy_node()


def test_lines_of_one_kind_differ_only_in_their_figures():
    """log_kind: a joint pressed on its end stop strikes it every few samples, and plant_sim
    says such strikes once a second per kind; another joint or stop is another kind."""
    from neural_block_control.nodes.common import log_kind

    def strike(joint: str, side: str, speed: float, n: int) -> str:
        return (f"the simulated arm struck {joint}'s {side} end stop (1 rad) at {speed:.3g} rad/s, t = {n * 0.005:.4f} "
                f"s: a real arm would strike its hard stop there ({n} strike(s) of this joint so far)")

    assert log_kind(strike("shoulder", "upper", 3.03, 1)) == log_kind(strike("shoulder", "upper", 0.0959, 330))
    assert log_kind(strike("shoulder", "upper", 3.03, 1)) != log_kind(strike("elbow", "upper", 3.03, 1))
    assert log_kind(strike("shoulder", "upper", 3.03, 1)) != log_kind(strike("shoulder", "lower", 3.03, 1))
