"""Which state meets which reference: the pairing rule of the controller nodes (ROS-free).

A controller answers the state of sample k with the reference around k: the joint controller
needs x_d(k), x_d(k+1), x_d(k+2) from one joint's preview windows (cover 3), the computed-
torque node (x_d, dx_d, ddx_d)(k) from every joint's windows (cover 1, one stream a joint).
Pairing takes the stamps of states and windows and says what to do, as events; the node
steps its controller and publishes (docs/ros_interface.md, "Reference windows"):

- a state waits (is buffered) until, in every stream, a window covers k .. k+cover-1 (the
  newest such window is used) -> Answer. It waits at most until the next state: a newer
  state refuses it -> Refuse (zero effort in the signals, the command not sent: its deadline
  has passed); so does a window that starts after k in a stream that has none covering k.
  In lockstep the plant sends no newer state before the command, so the state waits as long
  as it takes.
- the stamp of the last answered state again (the lockstep plant re-publishing) -> Repeat:
  the node re-sends the command it computed, the controller does not step (train) twice.
- a state at or before the newest accepted sample -> Dropped (stale).
- stamp discontinuities: a state more than `max_gap` samples after the newest accepted one,
  or before it, starts a new timeline. In lockstep at once (the plant never goes back nor
  skips: a restarted source); in realtime when the next state continues it (k, k+1): a
  single stray stamp is dropped, and two publishers on one topic do not reset the controller
  on every sample. Then -> Resync, and the next Answer or Refuse has `reset`: the node resets
  its controller from that state (its sample index, law and identifier start over, as at
  the start of a run) instead of refusing every state older than the old timeline's newest.
  Lost samples within max_gap are no discontinuity: the controller steps across the gap
  (core/controllers.py JointController.step with k).
- a window whose stamp is before the newest window's (the generator restarted) replaces the
  windows of its stream -> Resync of the reference; a window shorter than `cover` points, or
  whose points are not one sample apart, covers nothing -> WindowRefused, which names it.

Only the timing is judged here; what the values mean (finite, plausible) the controller
judges. Counts of everything are in `counts`.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any, Generic, Sequence, TypeVar, Union

from neural_block_control.loop.gate import MODES
from neural_block_control.loop.stamps import sample_index

P = TypeVar("P")  # a window point: x_d (joint controller), (x_d, dx_d, ddx_d) (computed torque)
#: windows kept per stream (newest last); the newest covering window is used
WINDOWS = 8
#: states further apart than this (s) are a stamp discontinuity, not lost samples
MAX_GAP_S = 0.5


def max_gap(t_ns: int) -> int:
    """MAX_GAP_S in samples of period t_ns (at least 1)."""
    return max(1, round(MAX_GAP_S * 1e9 / t_ns))


@dataclass(slots=True)
class Sample:
    """A state waiting for, or given, its reference: sample index, stamp, the node's values."""

    k: int
    stamp_ns: int
    state: Any


@dataclass(slots=True)
class Answer:
    """Step the controller on `sample` with `preview` (per stream, the points of k ..
    k+cover-1) and send the command. `reset`: reset the controller from this state first."""

    sample: Sample
    preview: tuple[tuple[Any, ...], ...]
    reset: bool = False


@dataclass(slots=True)
class Refuse:
    """No reference for `sample` in time: zero effort in its signals, counted; its command is
    not sent (a newer sample exists, the plant holds its newest command). `reset` as Answer."""

    sample: Sample
    reason: str
    reset: bool = False


@dataclass(slots=True)
class Repeat:
    """The last answered state again: re-send its command."""

    stamp_ns: int


@dataclass(slots=True)
class Dropped:
    """A state that is not answered (stale, or the first of what may be a new timeline)."""

    k: int
    stamp_ns: int
    reason: str


@dataclass(slots=True)
class Resync:
    """The stamps of `what` ("states", or "reference <stream>") jumped from sample `from_k`
    to `to_k`: the pairing follows the new timeline."""

    what: str
    from_k: int
    to_k: int

    def __str__(self) -> str:
        direction = "back" if self.to_k < self.from_k else "forward"
        text = f"the {self.what}' stamps jumped {direction} from sample {self.from_k} to {self.to_k}"
        if self.what == "states":
            return text + ": resynchronised, the controller restarts from this state"
        return text + ": its older windows are dropped"


@dataclass(slots=True)
class WindowRefused:
    """A window that can cover no sample: too short, or not on the sample grid."""

    stream: int
    k0: int
    reason: str


Event = Union[Answer, Refuse, Repeat, Dropped, Resync, WindowRefused]


@dataclass(slots=True)
class _Window(Generic[P]):
    k0: int
    points: tuple[P, ...]


class Pairing:
    """The pairing of one controller node; `state` and `reference` return what to do."""

    def __init__(self, t_ns: int, mode: str, *, streams: int = 1, cover: int = 3, max_gap: int = 100,
                 windows: int = WINDOWS, prefer: int | None = None) -> None:
        """`cover`: the points a window must hold from k on to answer sample k; `prefer`: how
        many the preview carries when the window has them (the delay-aware law looks further
        ahead and extrapolates from the last three where a window is shorter)."""
        if mode not in MODES:
            raise ValueError(f"mode {mode!r}: one of {', '.join(MODES)}")
        if t_ns <= 0 or streams < 1 or cover < 1 or max_gap < 1:
            raise ValueError("t_ns, streams, cover and max_gap must be positive")
        self.t_ns = t_ns
        self.mode = mode
        self.cover = cover
        self.prefer = max(cover, prefer or cover)
        self.max_gap = max_gap
        self.streams = streams
        self._windows: list[deque[_Window[Any]]] = [deque(maxlen=windows) for _ in range(streams)]
        self._short: list[_Window[Any] | None] = [None] * streams  # the newest too-short window
        self._grids: dict[int, tuple[int, ...]] = {}
        self._pending: Sample | None = None
        self._pending_reset = False
        self._answered_ns: int | None = None
        self._newest_k: int | None = None   # the newest accepted state's sample (None: none yet)
        self._candidate: int | None = None  # realtime: first sample of what may be a new timeline
        self.counts = {"answered": 0, "repeated_states": 0, "stale_states": 0, "no_reference": 0,
                       "resyncs": 0, "reference_resyncs": 0, "refused_windows": 0}

    # ---------------------------------------------------------------------------- states
    def state(self, stamp_ns: int, state: Any) -> list[Event]:
        """A state stamped `stamp_ns` carrying the node's values `state`."""
        if stamp_ns == self._answered_ns:
            self.counts["repeated_states"] += 1
            return [Repeat(stamp_ns)]
        pending = self._pending
        if pending is not None and pending.stamp_ns == stamp_ns:
            return []  # re-published while it waits for its window
        k = sample_index(stamp_ns, self.t_ns)
        events: list[Event] = []
        reset = False
        newest = self._newest_k
        if newest is None:
            reset = True  # the first state: the controller starts from it
        elif newest < k <= newest + self.max_gap:
            pass  # the next sample, or one after lost ones (the controller steps across the gap)
        elif k == newest:
            self.counts["stale_states"] += 1
            return [Dropped(k, stamp_ns, f"sample {k} was taken already (stale)")]
        elif self.mode == "realtime" and self._candidate != k - 1:
            self._candidate = k
            self.counts["stale_states"] += 1
            why = (f"older than sample {newest}, the newest taken (stale)" if k < newest else
                   f"{k - newest} samples after sample {newest}, the newest taken")
            return [Dropped(k, stamp_ns, why + "; taken as a new timeline if the next state follows it")]
        else:
            reset = True  # lockstep: at once; realtime: the second state of the new timeline
        if reset and newest is not None:
            self.counts["resyncs"] += 1
            events.append(Resync("states", newest, k))
            self._answered_ns = None  # a repeat of the old timeline's stamp is no repeat
        self._candidate = None
        if pending is not None:
            events.append(self._refuse(f"no reference window covering {self._span(pending.k)} came "
                                       f"before the next state; {self._why_uncovered(pending.k)}"))
        self._newest_k = k
        self._pending = Sample(k, stamp_ns, state)
        self._pending_reset = reset
        events += self._try_answer()
        return events

    # ---------------------------------------------------------------------------- references
    def reference(self, stream: int, stamp_ns: int, points: Sequence[Any],
                  offsets_ns: Sequence[int] | None = None) -> list[Event]:
        """A window of stream `stream` stamped `stamp_ns` (its first sample, k0): point i is
        sample k0 + i; `offsets_ns` (time_from_start) must then be i T for the points used."""
        k0 = sample_index(stamp_ns, self.t_ns)
        events: list[Event] = []
        windows = self._windows[stream]
        if windows and k0 < windows[-1].k0:
            self.counts["reference_resyncs"] += 1
            events.append(Resync(f"reference {stream}", windows[-1].k0, k0))
            windows.clear()
        window = _Window(k0, tuple(points))
        if len(points) < self.cover:
            self._short[stream] = window
            events.append(self._refuse_window(stream, k0, (
                f"{len(points)} point(s) cannot cover {self._span(k0)}: a window needs at least "
                f"{self.cover} (preview_points)")))
        elif offsets_ns is not None and tuple(offsets_ns) != self._grid(len(points)):
            events.append(self._refuse_window(stream, k0, (
                f"its points are at {list(offsets_ns[:4])}... ns from its stamp, not one sample "
                f"({self.t_ns} ns) apart")))
        else:
            if windows and windows[-1].k0 == k0:
                windows[-1] = window  # the same window again (a repeated tick)
            else:
                windows.append(window)
            short = self._short[stream]
            if short is not None and short.k0 <= k0:
                self._short[stream] = None
        if self._pending is not None:
            events += self._try_answer(newest=(stream, k0))
        return events

    # ---------------------------------------------------------------------------- inside
    def _span(self, k: int) -> str:
        return f"sample {k}" if self.cover == 1 else f"samples {k}..{k + self.cover - 1}"

    def _grid(self, n: int) -> tuple[int, ...]:
        """time_from_start of the points of an n-point window: 0, T, 2T, ..."""
        grid = self._grids.get(n)
        if grid is None:
            grid = self._grids[n] = tuple(i * self.t_ns for i in range(n))
        return grid

    def _covering(self, stream: int, k: int) -> tuple[Any, ...] | None:
        for window in reversed(self._windows[stream]):
            i = k - window.k0
            if 0 <= i and i + self.cover <= len(window.points):
                return window.points[i:i + self.prefer]
        return None

    def _try_answer(self, newest: tuple[int, int] | None = None) -> list[Event]:
        sample = self._pending
        assert sample is not None
        k = sample.k
        preview = []
        for stream in range(self.streams):
            points = self._covering(stream, k)
            if points is None:
                if newest is not None and newest[1] > k and self._covering(newest[0], k) is None:
                    # that stream has moved past it: no window of it will cover k
                    return [self._refuse(f"the reference windows moved past it: {self._why_uncovered(k)}")]
                return []
            preview.append(points)
        self._pending = None
        self._answered_ns = sample.stamp_ns
        self.counts["answered"] += 1
        return [Answer(sample, tuple(preview), self._pending_reset)]

    def _why_uncovered(self, k: int) -> str:
        """Why no window covers k, for the log: per stream that lacks one."""
        parts = []
        for s in range(self.streams):
            if self._covering(s, k) is not None:
                continue
            name = f"stream {s}: " if self.streams > 1 else ""
            short, windows = self._short[s], self._windows[s]
            if short is not None and short.k0 <= k and (not windows or windows[-1].k0 <= short.k0):
                parts.append(f"{name}the newest window (sample {short.k0}, {len(short.points)} point(s)) "
                             f"is too short to cover {self._span(k)}")
            elif not windows:
                parts.append(f"{name}no reference window arrived")
            else:
                w = windows[-1]
                parts.append(f"{name}the newest window covers samples {w.k0}..{w.k0 + len(w.points) - 1}")
        return "; ".join(parts)

    def _refuse(self, reason: str) -> Refuse:
        sample = self._pending
        assert sample is not None
        self._pending = None  # not `answered`: a repeat of its stamp gets no (zero) command
        self.counts["no_reference"] += 1
        return Refuse(sample, f"sample {sample.k}: {reason}", self._pending_reset)

    def _refuse_window(self, stream: int, k0: int, reason: str) -> WindowRefused:
        self.counts["refused_windows"] += 1
        return WindowRefused(stream, k0, f"the reference window of sample {k0} covers nothing: {reason}")
