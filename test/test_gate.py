"""The plant side's stamp rules and sample clock (loop/gate.py), table-driven, no DDS."""
from __future__ import annotations

import math

import pytest

from neural_block_control.loop.gate import (
    DUPLICATE,
    FRESH,
    FUTURE,
    LATE,
    OFF_GRID,
    STALE,
    TOO_OLD,
    StepGate,
)

T = 0.0025
T_NS = 2_500_000


def gate_at(k: int, *, realtime: bool, newest: int = -1, max_age: int = 4) -> StepGate:
    gate = StepGate(2, T, realtime=realtime, max_age=max_age)
    for _ in range(k):
        gate.close()
    gate.newest[0] = newest
    gate.published(k * T)
    return gate


# (mode, current sample, newest accepted for joint 0, stamp in ns, arrival offset in the
#  current sample as a fraction of T, verdict)
CASES = [
    ("realtime", 10, 9, 10 * T_NS, 0.1, FRESH),
    ("realtime", 10, 9, 10 * T_NS, 1.2, LATE),            # arrived after the sample ended
    ("realtime", 10, 8, 9 * T_NS, 0.1, LATE),             # the previous sample's, late
    ("realtime", 10, 9, 11 * T_NS, 0.1, FUTURE),          # ahead of the newest published
    ("realtime", 10, 9, 2010 * T_NS, 0.1, FUTURE),        # the probe's 2000 samples ahead
    ("realtime", 10, 9, 9 * T_NS, 0.1, DUPLICATE),
    ("realtime", 10, 9, 8 * T_NS, 0.1, STALE),            # older than the newest accepted
    ("realtime", 10, -1, -T_NS, 0.1, STALE),              # before sample 0
    ("realtime", 10, -1, 6 * T_NS, 0.1, LATE),                 # 4 samples old: still taken
    ("realtime", 10, -1, 5 * T_NS, 0.1, TOO_OLD),         # 5 > max_age 4
    ("realtime", 10, 9, 10 * T_NS + 1, 0.1, OFF_GRID),    # not k T_ns
    ("realtime", 10, 9, 10 * T_NS - 1_000_000, 0.1, OFF_GRID),
    ("lockstep", 10, 9, 10 * T_NS, 5.0, FRESH),           # lockstep: no deadline
    ("lockstep", 10, 8, 9 * T_NS, 0.1, STALE),            # lockstep answers the current sample only
    ("lockstep", 10, 10, 10 * T_NS, 0.1, DUPLICATE),      # a repeated answer to a re-published one
    ("lockstep", 10, 9, 11 * T_NS, 0.1, FUTURE),
]


@pytest.mark.parametrize("mode, k, newest, stamp, offset, verdict", CASES)
def test_a_commands_stamp_gets_its_verdict(mode, k, newest, stamp, offset, verdict):
    gate = gate_at(k, realtime=mode == "realtime", newest=newest)
    assert gate.classify(0, stamp, (k + offset) * T) == verdict
    accepted = verdict in (FRESH, LATE)
    assert gate.newest[0] == (stamp // T_NS if accepted else newest)


def test_fresh_commands_complete_the_sample_and_carry_their_latency():
    gate = gate_at(3, realtime=True)
    assert not gate.complete() and gate.waiting() == [0, 1]
    assert gate.classify(1, 3 * T_NS, 3 * T + 0.0004) == FRESH
    assert gate.waiting() == [0] and not gate.complete()
    assert gate.classify(0, 3 * T_NS, 3 * T + 0.0007) == FRESH
    assert gate.complete()
    row = gate.close()
    assert row.k == 3 and row.late == 0
    assert row.latency == pytest.approx((0.0007, 0.0004))
    assert row.arrival == pytest.approx((0.0007, 0.0004))
    assert gate.k == 4 and gate.waiting() == [0, 1]


def test_a_late_or_missing_command_is_counted_and_has_no_latency():
    gate = gate_at(3, realtime=True)
    gate.classify(0, 3 * T_NS, 3 * T + 0.0001)
    assert gate.classify(1, 3 * T_NS, 4.1 * T) == LATE   # came after the end of its sample
    row = gate.close()
    assert row.late == 1 and math.isnan(row.latency[1]) and math.isnan(row.arrival[1])


def test_latency_counts_from_the_first_publication_of_a_re_published_sample():
    gate = gate_at(0, realtime=False)
    gate.published(0.0)
    gate.published(0.2, again=True)
    assert gate.republished_at == 0.2
    gate.classify(0, 0, 0.25)
    gate.classify(1, 0, 0.3)
    row = gate.close()
    assert row.latency == pytest.approx((0.25, 0.3))
    assert all(math.isnan(a) for a in row.arrival)  # lockstep: the physics has no arrival time


@pytest.mark.parametrize("now, ended", [(0.0, False), (T - 1e-4, False), (T - 1e-6, True), (T, True),
                                        (3 * T, True)])
def test_a_realtime_sample_ends_at_its_period_on_the_wall_clock(now, ended):
    assert gate_at(0, realtime=True).ended(now) is ended


def test_stamps_and_instants_are_k_times_the_period():
    gate = gate_at(7, realtime=True)
    assert gate.stamp_ns() == 7 * T_NS and gate.stamp_ns(400) == 1_000_000_000
    assert gate.instant() == 7 * T
    with pytest.raises(ValueError):
        StepGate(0, T, realtime=True, max_age=4)
    with pytest.raises(ValueError):
        StepGate(2, 0.0, realtime=True, max_age=4)
