"""loop/pairing.py, table-driven: a sequence of states and reference windows in, the events
out (what the controller node does). Unit layer: no ROS."""
from __future__ import annotations

import pytest

from neural_block_control.loop.pairing import (
    Answer,
    Dropped,
    Pairing,
    Refuse,
    Repeat,
    Resync,
    WindowRefused,
)

T = 2_500_000


def window(k0: int, n: int) -> list[float]:
    """Points of a window starting at k0: x_d(k) = k / 10 (so a preview shows its samples)."""
    return [(k0 + i) / 10 for i in range(n)]


def short(event) -> str:
    if isinstance(event, Answer):
        return f"answer {event.sample.k}" + (" reset" if event.reset else "")
    if isinstance(event, Refuse):
        return f"refuse {event.sample.k}" + (" reset" if event.reset else "")
    if isinstance(event, Repeat):
        return f"repeat {event.stamp_ns // T}"
    if isinstance(event, Dropped):
        return f"drop {event.k}"
    if isinstance(event, Resync):
        return f"resync {event.what} {event.from_k}->{event.to_k}"
    if isinstance(event, WindowRefused):
        return f"window {event.k0} refused"
    raise AssertionError(event)


def feed(pairing: Pairing, step: str) -> list:
    """'s5': the state of sample 5; 'r3:23': a 23-point window at sample 3 (stream 0);
    'r1@3:5': stream 1; 's5+1': sample 5's stamp off by 1 ns."""
    if step.startswith("s"):
        k, _, off = step[1:].partition("+")
        return pairing.state(int(k) * T + int(off or 0), f"state {k}")
    stream, _, rest = step[1:].rpartition("@") if "@" in step else ("0", "", step[1:])
    k0, n = (int(x) for x in rest.split(":"))
    return pairing.reference(int(stream), k0 * T, window(k0, n), [i * T for i in range(n)])


def run(mode: str, steps: str, **kwargs) -> list[str]:
    pairing = Pairing(T, mode, **kwargs)
    out = []
    for step in steps.split():
        events = [short(e) for e in feed(pairing, step)]
        out.append(f"{step}: {', '.join(events)}" if events else f"{step}: -")
    return out


TABLE = [
    # the window first, then states one by one; the first state resets the controller
    ("lockstep", "r0:23 s0 s1 s2", {}, ["r0:23: -", "s0: answer 0 reset", "s1: answer 1", "s2: answer 2"]),
    # a state waits for its window
    ("lockstep", "s0 r0:23 s1", {}, ["s0: -", "r0:23: answer 0 reset", "s1: answer 1"]),
    # the plant re-publishes: answered from the cache; while waiting: nothing twice
    ("lockstep", "r0:23 s0 s0 s0", {}, ["r0:23: -", "s0: answer 0 reset", "s0: repeat 0", "s0: repeat 0"]),
    ("lockstep", "s0 s0 r0:23", {}, ["s0: -", "s0: -", "r0:23: answer 0 reset"]),
    # a 3-point window covers k..k+2 of its own sample only; the next state refuses the waiting one
    ("realtime", "r0:3 s0 s1 s2", {}, ["r0:3: -", "s0: answer 0 reset", "s1: -", "s2: refuse 1"]),
    # a window that starts after the waiting sample refuses it
    ("realtime", "s5 r6:23", {}, ["s5: -", "r6:23: refuse 5 reset"]),
    # ... and the controller was reset on that refusal: the next answer does not reset again
    ("realtime", "s5 r6:23 s6", {}, ["s5: -", "r6:23: refuse 5 reset", "s6: answer 6"]),
    # lost samples within max_gap: the controller steps across the gap (no reset)
    ("realtime", "r0:23 s0 s5", {}, ["r0:23: -", "s0: answer 0 reset", "s5: answer 5"]),
    # stale: at or before the newest sample taken
    ("realtime", "r0:23 s0 s3 s2", {}, ["r0:23: -", "s0: answer 0 reset", "s3: answer 3", "s2: drop 2"]),
    ("lockstep", "r0:23 s0 s1 s1+1", {}, ["r0:23: -", "s0: answer 0 reset", "s1: answer 1", "s1+1: drop 1"]),
    # stamps restart from 0 (lockstep: at once; the reference restarts too)
    ("lockstep", "r0:23 s0 s1 s2 r0:23 s0 s1", {},
     ["r0:23: -", "s0: answer 0 reset", "s1: answer 1", "s2: answer 2", "r0:23: -",
      "s0: resync states 2->0, answer 0 reset", "s1: answer 1"]),
    ("lockstep", "r10:23 s10 s11 r0:23 s0", {},
     ["r10:23: -", "s10: answer 10 reset", "s11: answer 11", "r0:23: resync reference 0 10->0",
      "s0: resync states 11->0, answer 0 reset"]),
    # realtime: when the next state follows it (one stray old stamp resets nothing)
    ("realtime", "r0:23 s0 s1 s2 s0 s1", {},
     ["r0:23: -", "s0: answer 0 reset", "s1: answer 1", "s2: answer 2", "s0: drop 0",
      "s1: resync states 2->1, answer 1 reset"]),
    ("realtime", "r0:23 s0 s1 s0 s2 s3", {},
     ["r0:23: -", "s0: answer 0 reset", "s1: answer 1", "s0: drop 0", "s2: answer 2", "s3: answer 3"]),
    # a jump forward beyond max_gap
    ("lockstep", "r0:23 s0 r20:23 s20", {"max_gap": 10},
     ["r0:23: -", "s0: answer 0 reset", "r20:23: -", "s20: resync states 0->20, answer 20 reset"]),
    ("realtime", "r0:23 s0 r20:23 s20 s21", {"max_gap": 10},
     ["r0:23: -", "s0: answer 0 reset", "r20:23: -", "s20: drop 20", "s21: resync states 0->21, answer 21 reset"]),
    # two publishers on one topic (realtime): the second timeline never takes over
    ("realtime", "r0:23 s10 s0 s11 s1 s12 s2", {},
     ["r0:23: -", "s10: answer 10 reset", "s0: drop 0", "s11: answer 11", "s1: drop 1", "s12: answer 12",
      "s2: drop 2"]),
    # a window too short for k..k+2 covers nothing: named at once, and in the refusal
    ("realtime", "r0:2 s0 s1", {}, ["r0:2: window 0 refused", "s0: -", "s1: refuse 0 reset"]),
    # the computed-torque node: every joint's window must cover k (cover 1, one stream a joint)
    ("lockstep", "s0 r0@0:23 r1@0:23 s1", {"streams": 2, "cover": 1},
     ["s0: -", "r0@0:23: -", "r1@0:23: answer 0 reset", "s1: answer 1"]),
    # one joint's windows moved past k while the other's is missing: refused
    ("realtime", "s0 r1@0:23 r0@1:23", {"streams": 2, "cover": 1},
     ["s0: -", "r1@0:23: -", "r0@1:23: refuse 0 reset"]),
    # ... but a window after k of a stream that still has one covering k refuses nothing
    ("realtime", "r0@0:23 s0 r0@1:23 r1@0:23", {"streams": 2, "cover": 1},
     ["r0@0:23: -", "s0: -", "r0@1:23: -", "r1@0:23: answer 0 reset"]),
]


@pytest.mark.parametrize("mode, steps, kwargs, expected", TABLE, ids=[f"{m}: {s}" for m, s, _, _ in TABLE])
def test_pairing_table(mode, steps, kwargs, expected):
    assert run(mode, steps, **kwargs) == expected


def test_the_preview_comes_from_the_newest_window_covering_k():
    pairing = Pairing(T, "lockstep")
    pairing.reference(0, 0, window(0, 23))
    pairing.reference(0, 2 * T, [9.0] * 23)
    (answer,) = pairing.state(3 * T, "q")
    assert answer.preview == ((9.0, 9.0, 9.0),) and answer.sample.state == "q"
    pairing2 = Pairing(T, "lockstep")
    pairing2.reference(0, 0, window(0, 23))
    (answer,) = pairing2.state(20 * T, "q")
    assert answer.preview == ((2.0, 2.1, 2.2),)


def test_a_longer_preview_is_given_where_the_window_has_it():
    """The delay-aware law prefers more points; the three the paper's law needs decide whether
    a sample is covered, and a window ending earlier gives what it has."""
    pairing = Pairing(T, "lockstep", prefer=6)
    pairing.reference(0, 0, window(0, 23))
    (answer,) = pairing.state(3 * T, "q")
    assert answer.preview == ((0.3, 0.4, 0.5, 0.6, 0.7, 0.8),)
    (answer,) = pairing.state(19 * T, "q")
    assert answer.preview == ((1.9, 2.0, 2.1, 2.2),)
    assert not any(isinstance(e, Answer) for e in pairing.state(21 * T, "q"))  # 21..23: not covered


def test_a_repeated_window_replaces_itself_and_older_windows_stay():
    pairing = Pairing(T, "lockstep", windows=2)
    pairing.reference(0, 0, window(0, 23))
    for _ in range(5):
        pairing.reference(0, 10 * T, window(10, 23))
    (answer,) = pairing.state(5 * T, "q")
    assert answer.preview == ((0.5, 0.6, 0.7),)


def test_the_reasons_name_what_was_missing():
    pairing = Pairing(T, "realtime")
    pairing.state(0, "q")
    (refused,) = pairing.state(T, "q")
    assert isinstance(refused, Refuse) and "no reference window arrived" in refused.reason
    pairing = Pairing(T, "realtime")
    (too_short,) = pairing.reference(0, 0, window(0, 2))
    assert "2 point(s) cannot cover samples 0..2" in too_short.reason and "at least 3" in too_short.reason
    pairing.state(0, "q")
    (refused,) = pairing.state(T, "q")
    assert "the newest window (sample 0, 2 point(s)) is too short to cover samples 0..2" in refused.reason
    pairing = Pairing(T, "realtime")
    pairing.reference(0, 0, window(0, 3))
    pairing.state(0, "q")
    pairing.state(T, "q")
    (refused,) = pairing.state(2 * T, "q")
    assert "the newest window covers samples 0..2" in refused.reason
    (off_grid,) = Pairing(T, "lockstep").reference(0, 0, window(0, 3), [0, 2 * T, 4 * T])
    assert isinstance(off_grid, WindowRefused) and "not one sample" in off_grid.reason
    pairing = Pairing(T, "lockstep")
    pairing.reference(0, 0, window(0, 23))
    pairing.state(5 * T, "q")
    resync, _ = pairing.state(0, "q")
    assert str(resync) == ("the states' stamps jumped back from sample 5 to 0: resynchronised, "
                           "the controller restarts from this state")


def test_a_refused_stamp_repeated_gets_no_command():
    pairing = Pairing(T, "lockstep")
    pairing.state(5 * T, "q")
    (refused,) = pairing.reference(0, 6 * T, window(6, 23))
    assert isinstance(refused, Refuse)
    (dropped,) = pairing.state(5 * T, "q")  # the lockstep plant re-publishing it
    assert isinstance(dropped, Dropped) and "taken already" in dropped.reason


def test_counts():
    pairing = Pairing(T, "realtime")
    for step in "r0:23 s0 s0 s1 s0 r0:2 s3 s3".split():
        feed(pairing, step)
    assert pairing.counts == {"answered": 3, "repeated_states": 2, "stale_states": 1, "no_reference": 0,
                              "resyncs": 0, "reference_resyncs": 0, "refused_windows": 1}


def test_bad_arguments():
    with pytest.raises(ValueError, match="mode"):
        Pairing(T, "fast")
    with pytest.raises(ValueError):
        Pairing(0, "lockstep")
