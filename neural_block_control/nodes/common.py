"""What every node of the control loop shares: parameters declared from parameters.SCHEMAS,
the QoS of docs/ros_interface.md, sample stamps, and a main() with clean shutdown.

Parameters: each is declared with its description, range (FloatingPointRange /
IntegerRange) and read_only flag, then checked by parameters.validate, the same function
`nbc simulate` and `nbc run` use, so a value a node rejects is rejected everywhere with the
same message (node, key, value, what is allowed). Values are declared with dynamic typing so
that `duration: 20` is accepted for a float; the schema converts and checks the type.

Shutdown: rclpy's own signal handlers are not installed (SignalHandlerOptions.NO); SIGINT
and SIGTERM set a flag the executor checks after each wake-up (it wakes at least every
50 ms), so a node exits within a fraction of a second of either signal. A second signal
ends the process at once. A teardown that hangs in the middleware after the node's work is
bounded (loop/teardown.py): its traceback in the log, then exit status EXIT_TEARDOWN_HUNG.
"""
from __future__ import annotations

import gc
import math
import os
import re
import signal
import sys
import time
import traceback
from typing import Any, Callable, Hashable, Iterable, Mapping, Sequence

import rclpy
import rclpy.logging
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import String

from neural_block_control.loop import pairing
from neural_block_control.loop.safety import STATES
from neural_block_control.loop.teardown import bounded_teardown
from neural_block_control.nodes.executor import LeanExecutor
from neural_block_control.params.schema import SCHEMAS, Param, validate

#: exit status of a node started with a parameter it rejects (same as `nbc` on a bad config)
EXIT_BAD_PARAMETER = 2
#: exit status of a node whose run raised (its traceback in the log), as Python's own
EXIT_FAILED = 1
NAN = math.nan
_FLOAT_MAX = sys.float_info.max


def log_kind(line: str) -> str:
    """A log line without its figures: lines of one kind differ in them only (the age of a
    drive's newest state, the speed and count of an end-stop strike), so LoopNode.log_due
    throttles per kind."""
    return re.sub(r"\d+(\.\d+)?", "#", line)


class ParameterError(ValueError):
    """A parameter value a node cannot start with; the message names node, key and value."""


# ------------------------------------------------------------------------------ parameters
def descriptor(param: Param) -> ParameterDescriptor:
    """The ROS descriptor of a schema entry: description, range, choices, read_only."""
    text = param.description
    if param.choices:
        text += f" (one of: {', '.join(param.choices)})"
    d = ParameterDescriptor(description=text, read_only=param.read_only, dynamic_typing=True)
    if param.choices:
        d.additional_constraints = "one of: " + ", ".join(param.choices)
    bounded = param.low != -math.inf or param.high != math.inf
    if bounded and param.type is float:
        d.floating_point_range = [FloatingPointRange(
            from_value=max(param.low, -_FLOAT_MAX), to_value=min(param.high, _FLOAT_MAX), step=0.0)]
        if param.open_low:
            d.additional_constraints = f"> {param.low:g}"
    elif bounded and param.type is int:
        d.integer_range = [IntegerRange(
            from_value=int(max(param.low, -2**63)), to_value=int(min(param.high, 2**63 - 1)), step=1)]
    return d


def _plain(value: Any) -> Any:
    """ROS arrays (array.array, numpy) as lists."""
    if isinstance(value, (list, tuple)) or type(value).__name__ in ("array", "ndarray"):
        return list(value)
    return value


def declare_from_schema(node: Node, kind: str, *,
                        extra: Iterable[str] | Callable[[dict[str, Any]], Iterable[str]] = (),
                        validator: Callable[[Mapping[str, Any], str], dict[str, Any]] | None = None
                        ) -> dict[str, Any]:
    """Declare the parameters of SCHEMAS[kind] (plus `extra` names, typed by their value; a
    callable gets the schema's raw values first, e.g. to name the robot-table keys of the
    joints) and return them validated; ParameterError (naming node, key, value, allowed) if
    one is bad.

    Each parameter is first declared without range so that a bad value does not raise inside
    rclpy with a message of its own; once the whole set is valid the full descriptors
    (ranges, read_only) are applied."""
    name = node.get_name()
    schema = SCHEMAS[kind]
    values: dict[str, Any] = {}
    loose = ParameterDescriptor(dynamic_typing=True)
    for param in schema:
        default = None if (isinstance(param.default, list) and not param.default) else param.default
        value = node.declare_parameter(param.name, default, ParameterDescriptor(
            description=param.description, dynamic_typing=True)).value
        if value is not None:
            values[param.name] = _plain(value)
    extra_names = list(extra(dict(values)) if callable(extra) else extra)
    for key in extra_names:
        value = node.declare_parameter(key, None, loose).value
        if value is not None:
            values[key] = _plain(value)
    try:
        result = validator(values, name) if validator else validate(kind, values, node=name)
    except ValueError as error:
        raise ParameterError(str(error)) from None
    # what validation derived (a URDF robot's joints and home posture) is what the node reads
    # back (`ros2 param get`, the conformance kit), set while the descriptors are still loose
    derived = [Parameter(param.name, value=result[param.name]) for param in schema
               if result.get(param.name) not in (None, []) and result[param.name] != values.get(param.name)]
    if derived:
        node.set_parameters(derived)
    for param in schema:
        node.set_descriptor(param.name, descriptor(param))
    _warn_unknown(node, {p.name for p in schema} | set(extra_names))
    node.add_on_set_parameters_callback(lambda params: _reject_changes(node, params))
    return result


def _warn_unknown(node: Node, declared: set[str]) -> None:
    """Overrides this node does not declare are ignored by rclpy; name the likely typos (keys
    no node of this package declares: a `/**` key meant for another node is not a typo)."""
    known = {p.name for schema in SCHEMAS.values() for p in schema} | {"use_sim_time"}
    overrides = getattr(node, "_parameter_overrides", {})
    unknown = sorted(k for k in overrides if k not in declared and k not in known)
    if unknown:
        node.get_logger().warn(f"ignoring parameter(s) {', '.join(unknown)}: not declared by "
                               f"{node.get_name()} (typo?)")


def settle_parameter(node: Node, name: str, value: Any) -> None:
    """Set a parameter the node overrides for itself (a bridge to hardware ignores auto_arm),
    so that what it reads (`ros2 param get`) is what the node does."""
    node._settling = True   # type: ignore[attr-defined]
    try:
        result = node.set_parameters([Parameter(name, value=value)])[0]
    finally:
        node._settling = False   # type: ignore[attr-defined]
    if not result.successful:
        raise RuntimeError(f"{node.get_name()}: could not settle {name} = {value!r}: {result.reason}")


def _reject_changes(node: Node, params: Sequence[Any]) -> SetParametersResult:
    """Parameters are applied at start-up: a change at run time would silently not act. A
    node settling one itself (settle_parameter) passes."""
    names = [p.name for p in params if p.name != "use_sim_time"]
    if not names or getattr(node, "_settling", False):
        return SetParametersResult(successful=True)
    return SetParametersResult(successful=False, reason=(
        f"{node.get_name()}: {', '.join(names)} take effect at start-up only; restart the node"))


# ------------------------------------------------------------------------------ QoS
def loop_qos(mode: str, reliability: str = "auto", depth: int = 0) -> QoSProfile:
    """State and effort-command topics: lockstep reliable keep-last 10, realtime best effort
    keep-last 1 (a stale sample is worth nothing); `qos.reliability`/`qos.depth` override."""
    if reliability == "auto":
        reliability = "best_effort" if mode == "realtime" else "reliable"
    if depth == 0:
        depth = 1 if mode == "realtime" else 10
    policy = ReliabilityPolicy.BEST_EFFORT if reliability == "best_effort" else ReliabilityPolicy.RELIABLE
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=policy,
                      durability=DurabilityPolicy.VOLATILE)


#: /<joint>/reference and /clock: reliable, keep last 10
REFERENCE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                           reliability=ReliabilityPolicy.RELIABLE)
CLOCK_QOS = REFERENCE_QOS
#: controller_signals and step_timing: reliable keep-last 1000, transient local, so a
#: recorder or monitor that matches a little late still gets the first samples
RECORD_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: the bridge's safety state: reliable, keep last 1, transient local (latched, as
#: robot_description): a controller that starts or matches late gets the state in force
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: /joint_states: reliable keep-last 1000, volatile (RViz-style consumers expect no replay)
JOINT_STATES_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                              reliability=ReliabilityPolicy.RELIABLE)


def follow_safety_state(node: "LoopNode", topic: str, on_state: Callable[[str], None]) -> None:
    """Subscribe `node` to the bridge's safety state on `topic` (std_msgs/String, LATCHED_QOS;
    '' subscribes to nothing) and hand each state of loop/safety.STATES to `on_state`; any
    other text is warned about (at most once a second) and ignored."""
    if not topic:
        return

    def on_message(msg: String) -> None:
        if msg.data not in STATES:
            if node.log_due("unknown safety state"):
                node.get_logger().warn(f"ignoring an unknown safety state {msg.data!r} on {topic}")
            return
        on_state(msg.data)

    node.create_subscription(String, topic, on_message, LATCHED_QOS)


def stop_on_signals(target: Any) -> None:
    """SIGINT and SIGTERM set `target.stop`: a node that runs its own loop (recorder, player)
    ends it, closes what it writes and exits 0."""
    def stop(_signum: int, _frame: Any) -> None:
        target.stop = True

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)


def realtime_scheduling(node: Node, mode: str, priority: int) -> bool:
    """SCHED_FIFO at `priority` for every thread of this process (rclpy's, Fast DDS's), in
    realtime mode: a command must not wait behind a background process for its core
    (measured here, 400 Hz: 99.96 % fresh commands, against ~99 % with the default
    scheduler). True if applied; not permitted: a warning, the default scheduler."""
    if mode != "realtime" or priority <= 0:
        return False
    try:
        threads = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        threads = [0]
    try:
        for tid in threads:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        node.get_logger().warn(
            f"thread_priority {priority}: SCHED_FIFO is not permitted here (needs CAP_SYS_NICE or "
            "an rtprio limit, see `ulimit -r`): running with the default scheduler, expect more "
            "late commands")
        return False
    except (OSError, AttributeError) as error:  # not Linux
        node.get_logger().warn(f"thread_priority {priority}: {error}; running with the default scheduler")
        return False
    node.get_logger().info(f"SCHED_FIFO priority {priority} for {len(threads)} threads")
    return True


# ------------------------------------------------------------------------------ what a node refuses
#: a warning of one kind at most this often (s); everything is counted
THROTTLE_S = 1.0


def warn_malformed(node: "LoopNode", what: str, error: Exception) -> None:
    """Bytes on the `what` subscription that are not a message (loop/codec.CodecError):
    counted in node.malformed, warned about at most once a second per `what`, never answered."""
    node.malformed += 1
    if node.log_due(("malformed", what)):
        node.get_logger().warn(f"ignoring a malformed {what} message: {error} ({node.malformed} so far)")


def log_pairing_event(node: "LoopNode", event: Any, counts: Mapping[str, int]) -> None:
    """The log line of a loop/pairing event that is not a plain answer (each kind at most
    once a second; `counts`, Pairing.counts, counts them all)."""
    kind = type(event)
    if not node.log_due(kind):
        return
    log = node.get_logger()
    if kind is pairing.Refuse:
        log.warn(f"refused {event.reason} (zero effort, no command); "
                 f"{counts['no_reference']} refused so far")
    elif kind is pairing.Dropped:
        log.warn(f"not answering the state of sample {event.k}: {event.reason}; "
                 f"{counts['stale_states']} so far")
    elif kind is pairing.Resync:
        log.warn(str(event))
    elif kind is pairing.WindowRefused:
        log.warn(f"{event.reason}; {counts['refused_windows']} so far")


# ------------------------------------------------------------------------------ main
#: with use_sim_time, rclpy's time source reads /clock at most this often (s): the nodes of the
#: loop take their sample time from message stamps, ROS time only stamps logs, so it may lag
#: by this much; waking on every tick would cost ~90 us of CPU per sample and node
SIM_TIME_POLL_S = 0.02


class LoopNode(Node):
    """Base of the nodes: an exit code, a hook to stop the executor from a callback, and the
    subscriptions the executor waits on at most once per period (`throttled`)."""

    exit_code = 0
    #: what count_sample() counts, for the CPU summary
    unit = "sample"
    #: the loop's nodes set these from their parameters (realtime_scheduling)
    mode = ""
    thread_priority = 0

    def __init__(self, name: str, **kwargs: Any) -> None:
        super().__init__(name, **kwargs)
        self.executor_: LeanExecutor | None = None
        self.samples = 0
        self.malformed = 0  # messages that did not decode (warn_malformed)
        self._logged: dict[Hashable, float] = {}   # when each kind of warning last went out
        self._cpu0: float | None = None
        self.throttled: dict[Any, float] = {}
        clock_sub = getattr(self._time_source, "_clock_sub", None)  # rclpy 7.1 (Jazzy)
        if clock_sub is not None:
            self.throttled[clock_sub] = SIM_TIME_POLL_S
            clock_sub.callback = self._sim_time_guard(clock_sub.callback)

    def _sim_time_guard(self, callback: Callable[[Any], None]) -> Callable[[Any], None]:
        """rclpy's /clock callback raises on a time it cannot take (a negative one): that
        /clock message is counted and warned about instead of ending the node."""
        def guarded(msg: Any) -> None:
            try:
                callback(msg)
            except ValueError as error:
                warn_malformed(self, "/clock (ROS time)", error)

        return guarded

    def log_due(self, kind: Hashable, period_s: float = THROTTLE_S) -> bool:
        """Whether a log line of `kind` may go out now: at most one per `period_s`, decided
        before the line is formatted; the caller counts every occurrence and says how many
        in the line. Not rclpy's throttle_duration_sec: rclpy finds a log call's site from the
        caller's frame and source line on every call, suppressed or not (0.44 ms for a line
        that goes out, 0.47 ms for one its throttle suppresses, here: more than a controller's
        whole sample), so its throttle is paid on every sample of a fault that repeats
        (a reference generator starved on an overloaded host made the controllers' CPU per
        sample more than double) just when the host has least to spare."""
        now = time.monotonic()
        if now - self._logged.get(kind, -math.inf) < period_s:
            return False
        self._logged[kind] = now
        return True

    def count_sample(self) -> None:
        """One sample handled; CPU time is accounted from the first one (start-up excluded)."""
        if self._cpu0 is None:
            self._cpu0 = time.process_time()
            self._thread0 = time.thread_time()
        self.samples += 1

    def cpu_summary(self) -> str:
        if self._cpu0 is None or self.samples < 2:
            return "no samples"
        cpu = time.process_time() - self._cpu0
        main = time.thread_time() - self._thread0
        unit = self.unit
        return (f"{self.samples} {unit}s, CPU {cpu:.3f} s ({1e6 * cpu / self.samples:.0f} us per {unit}, "
                f"{1e6 * main / self.samples:.0f} us in the executor thread)")

    def stop(self, exit_code: int = 0) -> None:
        """End spin() after this callback (e.g. the plant when its run is over)."""
        self.exit_code = exit_code
        if self.executor_ is not None:
            self.executor_.request_stop()

    def run(self, executor: LeanExecutor) -> None:
        """Spin until stopped; nodes with their own loop override this."""
        executor.spin()

    def on_shutdown(self) -> None:
        """Called once after spin() returns, before the node is destroyed (summaries)."""


def main_for(node_class: type[LoopNode], argv: Sequence[str] | None = None) -> int:
    """Run one node: init, signals, the executor, clean teardown; the process exit code.

    2 for a parameter the node rejects (logged with node, key, value and what is allowed),
    0 after SIGINT/SIGTERM or when the node ends its run by itself. A teardown that hangs
    ends the process with loop.teardown.EXIT_TEARDOWN_HUNG instead."""
    args = list(sys.argv if argv is None else argv)
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as error:  # malformed --ros-args or parameter file
        print(f"[ERROR] {node_class.__name__}: cannot start: {error}", file=sys.stderr)
        return EXIT_BAD_PARAMETER
    executor = LeanExecutor()
    signals = {"count": 0}

    def on_signal(signum: int, _frame: Any) -> None:
        signals["count"] += 1
        if signals["count"] > 1:  # second signal: do not wait for a clean stop
            signal.signal(signum, signal.SIG_DFL)
            signal.raise_signal(signum)
        executor.request_stop()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    node: LoopNode | None = None
    code = 0
    try:
        try:
            node = node_class()
        except ParameterError as error:  # the message starts with the node's name
            rclpy.logging.get_logger(str(error).split(":", 1)[0]).error(str(error))
            return EXIT_BAD_PARAMETER
        node.executor_ = executor
        executor.add_node(node)
        for subscription, period in node.throttled.items():
            executor.throttle(subscription, period)
        realtime_scheduling(node, node.mode, node.thread_priority)
        gc.collect()
        gc.freeze()  # start-up objects are never collected: shorter GC pauses in the loop
        if not executor.stop_requested:
            node.run(executor)
        node.on_shutdown()
        node.get_logger().info(node.cpu_summary())
        code = node.exit_code
    except KeyboardInterrupt:
        code = 0
    except Exception:  # in the log before the teardown, which may not return
        traceback.print_exc()
        code = EXIT_FAILED
    finally:
        with bounded_teardown():  # a hang in the middleware: traceback, then EXIT_TEARDOWN_HUNG
            executor.shutdown(timeout_sec=0.5)
            if node is not None:
                node.destroy_node()
            rclpy.try_shutdown()
        for s, handler in previous.items():
            signal.signal(s, handler)
    return code
