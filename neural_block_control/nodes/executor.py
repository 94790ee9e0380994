"""A single-threaded executor with a small cost per wake-up, for the nodes of the control loop.

Why not rclpy's SingleThreadedExecutor: on every wake-up it rebuilds the wait set in Python
(filters, an ExitStack over every handle, a Task and two coroutines per callback, and two
guard-condition triggers that cost one more wake-up each). Measured here (2 cores, Fast DDS,
JointState ping-pong between two processes) that is 0.39 ms round trip and 2300 round
trips/s, against 0.23 ms and 3900/s with this executor; a lockstep step crosses three such
hops. rclpy 7.1's EventsExecutor was no alternative: here it spins at 100 % CPU when idle,
stalls the ping-pong and ignores SIGINT and SIGTERM (seen with rclpy 7.1.6 here).

What it does differently, for the same semantics on what our nodes use (subscriptions,
timers, services, guard conditions, QoS event handlers; no clients, no coroutine callbacks):

- the entity lists and the wait sets are built once and rebuilt only when the executor is
  woken (rclpy wakes it whenever an entity is created or destroyed, or a node added);
- a ready subscription's message is taken and its callback called directly (plain functions
  only), `take_limit` messages per wake-up (1 for the loop's nodes: no empty take);
- subscriptions can be throttled (`throttle`): for consumers that need not wake on every
  sample (a recorder-like sink, the time source's /clock). They are waited on together, in
  the first wait after their period is over (a node without traffic waits at most its
  timeout), and then drained. Their messages wait in each subscription's DDS history
  meanwhile, so its depth must cover one period (with keep-last 1 the newest wins, which is
  what a clock reader wants);
- services (parameter services, a bridge's ~/arm) and QoS event handlers (incompatible QoS /
  type warnings) are waited on every `poll_period`-th wake-up, whenever a wait timed out, and
  in the first wait at least FULL_WAIT_MAX_S after the last that did, not on every wake-up: a
  request or event stays pending until taken, so a call is at most a few samples late on a
  busy node and immediate on an idle one. (By count alone, a node woken only by a 50 ms timer,
  a bridge waiting for its controllers, answered each call a second late: 20 wake-ups.)

It uses rclpy's internal WaitSet binding the way rclpy.wait_for_message does; it is written
for, and tested with, rclpy 7.1 (Jazzy). Everything runs in the thread calling spin().
"""
from __future__ import annotations

import inspect
import time
from typing import Any, Callable, Optional

from rclpy.exceptions import InvalidHandle
from rclpy.executors import Executor, ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.subscription import Subscription


def _run_coroutine(result: Any) -> None:
    """Drive a coroutine (a waitable's execute) to completion without an event loop."""
    if inspect.iscoroutine(result):
        try:
            while True:
                result.send(None)
        except StopIteration:
            pass


#: s after a wait on the services and QoS events within which the next such wait comes, however
#: few the wake-ups (a loop node's every poll_period-th wake-up comes sooner)
FULL_WAIT_MAX_S = 0.02
#: messages taken from a throttled subscription per wake-up (its whole history, in practice)
THROTTLED_TAKE_LIMIT = 10_000


class LeanExecutor(Executor):
    """Executes callbacks of the added nodes in the thread that calls spin()/spin_once()."""

    def __init__(self, *, context: Any = None, take_limit: int = 1, poll_period: int = 20) -> None:
        """take_limit: messages taken from a ready subscription per wake-up (1 suits a loop
        with one message per topic and sample: no empty take; more suits bursts).
        poll_period: services and QoS events are waited on every poll_period-th wake-up
        and whenever a wait timed out (an idle node answers `ros2 param` at once)."""
        super().__init__(context=context)
        self.take_limit = take_limit
        self.poll_period = poll_period
        self._stale = True
        self._hot: Any = None
        self._full: Any = None
        self._subs: dict[int, tuple[Any, Subscription, bool]] = {}
        self._sub_handles: list[Any] = []
        self._throttle: dict[int, float] = {}      # handle pointer -> period (s)
        self._throttled: list[Any] = []            # their handles
        self._throttle_period = 0.0
        self._due = 0.0                            # monotonic time they are waited on again
        self._timers: list[Any] = []
        self._services: list[Any] = []
        self._guards: list[Any] = []
        self._waitables: list[Any] = []
        self._spins = 0
        self._idle = True
        self._full_due = 0.0                       # monotonic time a full wait is due by (FULL_WAIT_MAX_S)
        self._stop_requested = False
        self._ok = self._context.handle.ok

    # ----------------------------------------------------------------------------- control
    def wake(self) -> None:
        """Rebuild the wait set on the next wake-up (rclpy calls this on every entity change)."""
        self._stale = True
        super().wake()

    def throttle(self, subscription: Subscription, period_s: float) -> None:
        """Wait on `subscription` at most once every `period_s` seconds (> 0), taking all it
        holds each time (see the module docstring for when that is right); the throttled
        subscriptions are waited on together, at the smallest period given."""
        if not period_s > 0.0:
            raise ValueError(f"throttle period {period_s!r} s: must be > 0")
        self._throttle[subscription.handle.pointer] = float(period_s)
        self.wake()

    def request_stop(self) -> None:
        """Make spin() return after the current wake-up (safe from a signal handler)."""
        self._stop_requested = True

    @property
    def stop_requested(self) -> bool:
        return self._stop_requested

    def spin(self, poll_period: float = 0.05, condition: Callable[[], bool] = lambda: False) -> None:
        """Execute callbacks until request_stop(), shutdown, the context ends or `condition()`.

        The wait times out every `poll_period` seconds so Python signal handlers (which run
        only between bytecodes) get to run promptly."""
        while not (self._stop_requested or self._is_shutdown or condition()):
            if not self._ok():
                return
            self.spin_once(poll_period)

    # ----------------------------------------------------------------------------- waiting
    def _rebuild(self) -> None:
        self._stale = False
        nodes = list(self.get_nodes())
        subs = [s for n in nodes for s in n.subscriptions]
        self._subs = {s.handle.pointer: (s.handle, s, s._callback_type is Subscription.CallbackType.MessageOnly)
                      for s in subs}
        self._sub_handles = [s.handle for s in subs if s.handle.pointer not in self._throttle]
        self._throttled = [s.handle for s in subs if s.handle.pointer in self._throttle]
        self._throttle_period = min((self._throttle[h.pointer] for h in self._throttled), default=0.0)
        self._timers = [t for n in nodes for t in n.timers]
        self._services = [s for n in nodes for s in n.services]
        self._guards = [g for n in nodes for g in n.guards] + [self._guard, self._sigint_gc]
        self._waitables = [w for n in nodes for w in n.waitables]
        if any(True for n in nodes for _ in n.clients):
            raise NotImplementedError("LeanExecutor does not execute service clients")
        events = sum(w.get_num_entities().num_events for w in self._waitables)
        handle = self._context.handle
        counts = (len(subs), len(self._guards), len(self._timers), 0)
        self._hot = _rclpy.WaitSet(*counts, 0, 0, handle)
        self._full = _rclpy.WaitSet(*counts, len(self._services), events, handle)

    def spin_once(self, timeout_sec: Optional[float] = None) -> None:
        """Wait for work (at most timeout_sec; None: forever) and execute all that is ready."""
        if self._stale:
            self._rebuild()
        self._spins += 1
        now = time.monotonic()
        full = (self._idle or timeout_sec is None or self._spins % self.poll_period == 0
                or now >= self._full_due)
        if full:
            self._full_due = now + FULL_WAIT_MAX_S
        wait_ns = -1 if timeout_sec is None else int(timeout_sec * 1e9)
        # the throttled subscriptions join the first wait after they are due (no wake-up of
        # its own for that: on a loop node the next sample comes first, an idle node waits
        # at most timeout_sec)
        due = bool(self._throttled) and now >= self._due
        ws = self._full if full else self._hot
        try:
            ws.clear_entities()
            for handle in self._sub_handles:
                ws.add_subscription(handle)
            if due:
                for handle in self._throttled:
                    ws.add_subscription(handle)
            for gc in self._guards:
                ws.add_guard_condition(gc.handle)
            for timer in self._timers:
                ws.add_timer(timer.handle)
            if full:
                for service in self._services:
                    ws.add_service(service.handle)
                for waitable in self._waitables:
                    waitable.add_to_wait_set(ws)
        except InvalidHandle:
            self._stale = True  # an entity was destroyed under us: rebuild next time
            return
        started = time.monotonic()
        ws.wait(wait_ns)
        if self._is_shutdown:
            return
        if not self._ok():
            raise ExternalShutdownException()
        worked = self._dispatch(ws, full)
        # idle: the wait ran its course with nothing to do. A full wait can also return at
        # once with nothing ready (a QoS event condition that stays triggered in
        # rmw_fastrtps_cpp): that is no reason for another full wait, which would spin
        timed_out = wait_ns >= 0 and time.monotonic() - started >= 0.5 * wait_ns / 1e9
        self._idle = not worked and timed_out

    def _dispatch(self, ws: Any, full: bool) -> bool:
        """Execute what is ready; False when nothing was (the wait timed out)."""
        ready_guards = ws.get_ready_entities("guard_condition")
        if ready_guards:
            for gc in self._guards:
                if gc.handle.pointer in ready_guards:
                    if gc is self._guard:
                        self._stale = True
                    elif gc.callback is not None:
                        gc._executor_triggered = False
                        _run_coroutine(gc.callback())
        ready_timers = ws.get_ready_entities("timer") if self._timers else ()
        if ready_timers:
            for timer in self._timers:
                try:
                    handle = timer.handle
                    if handle.pointer in ready_timers and handle.is_timer_ready():
                        handle.call_timer()
                        _run_coroutine(timer.callback())
                except InvalidHandle:
                    self._stale = True
        ready_subs = ws.get_ready_entities("subscription")
        if ready_subs:
            subs, limit = self._subs, self.take_limit
            for pointer in ready_subs:
                entry = subs.get(pointer)
                if entry is None:
                    continue
                handle, sub, message_only = entry
                throttled = pointer in self._throttle
                if throttled:  # drained now, waited on again one period later
                    self._due = time.monotonic() + self._throttle_period
                try:
                    for _ in range(THROTTLED_TAKE_LIMIT if throttled else limit):
                        info = handle.take_message(sub.msg_type, sub.raw)
                        if info is None:
                            break
                        if message_only:
                            sub.callback(info[0])
                        else:
                            sub.callback(*info)
                except InvalidHandle:
                    self._stale = True
        if not full:
            return bool(ready_guards or ready_timers or ready_subs)
        ready_services = ws.get_ready_entities("service")
        if ready_services:
            for service in self._services:
                try:
                    if service.handle.pointer not in ready_services:
                        continue
                    taken = service.handle.service_take_request(service.srv_type.Request)
                    if taken is None or taken[1] is None:
                        continue
                    request, header = taken
                    response = service.callback(request, service.srv_type.Response())
                    service.send_response(response, header)
                except InvalidHandle:
                    self._stale = True
        for waitable in self._waitables:
            try:
                if waitable.is_ready(ws):
                    _run_coroutine(waitable.execute(waitable.take_data()))
            except InvalidHandle:
                self._stale = True
        return bool(ready_guards or ready_timers or ready_subs or ready_services)
