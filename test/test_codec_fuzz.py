"""Property-based fuzzing of the decoders of loop/codec.py (hypothesis): random bytes and
mutated good messages (bit flips, overwritten bytes and counts, cuts, insertions, deletions,
appended junk, the other byte order) of every kind the loop decodes: a controller's state, a
plant's effort command, a controller's signals, a reference window and /clock. Whatever the
bytes, a decoder returns a well-typed message or raises CodecError: never another exception,
never a hang. A decoder with a name cache decodes as a fresh one does, whatever came before.

How many: NBC_FUZZ_MESSAGES mutated messages per kind (default 400: seconds in `make test`),
plus half as many of random bytes; for the soak, 20000 a kind is 100 000 mutated in all:

    NBC_FUZZ_MESSAGES=20000 .venv/bin/python -m pytest -q -s test/test_codec_fuzz.py

Each test prints its counts, refusals and time (with -s). The examples database is off and
hypothesis keeps its other files in a temporary directory (below), not in the tree.

Every test here is slow (in `make test` and `make soak`): `make test-fast` does not even
collect this module, nor load hypothesis's pytest plugin (importing hypothesis costs about a
quarter of a second in every process of the unit layer).
"""
from __future__ import annotations

import atexit
import math
import os
import shutil
import struct
import tempfile
import time
from typing import Any, Callable

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.configuration import set_hypothesis_home_dir

# hypothesis keeps files in ./.hypothesis by default: a temporary directory instead
_HOME = tempfile.mkdtemp(prefix="nbc-hypothesis-")
set_hypothesis_home_dir(_HOME)
atexit.register(shutil.rmtree, _HOME, True)

from neural_block_control.loop import codec

MESSAGES = int(os.environ.get("NBC_FUZZ_MESSAGES", "400"))
SETTINGS = settings(deadline=None, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def _swap_order(data: bytes) -> bytes:
    """The same bytes with the other byte-order flag: a foreign-endian reading of them."""
    return data[:1] + bytes([data[1] ^ 1]) + data[2:] if len(data) > 1 else data


def _seeds() -> dict[str, list[bytes]]:
    signals = ["reference", "position", "tracking_error", "effort", "saturated", "refused", "x1", "w1_0"]
    states = [codec.encode_joint_state(k * 2_500_000, ["shoulder"], [0.1 * k], [0.2], [0.3]) for k in (0, 1, 7999)]
    states.append(codec.encode_joint_state(10, ["elbow"], [1.0], [], [2.0]))  # no velocity
    return {
        "state": states,
        "command": [codec.encode_joint_state(2_500_000, ["shoulder"], (), (), (13.5,)),
                    codec.encode_joint_state(0, ["elbow"], (), (), ())],
        "signals": [codec.JointStateTemplate(signals).encode(5_000_000, [float(i) for i in range(len(signals))]),
                    codec.encode_joint_state(5, ["shoulder", "elbow"], [1.0, 2.0], [3.0, 4.0], [5.0, 6.0])],
        "reference": [codec.encode_trajectory(k * 2_500_000, "shoulder", [0.1] * n, [0.2] * n, [0.3] * n, 2_500_000)
                      for k, n in ((0, 23), (10, 3), (20, 2))],
        "clock": [codec.encode_clock(2_500_000), codec.encode_clock(0)],
    }


SEEDS = _seeds()
DECODERS: dict[str, Callable[[bytes], Any]] = {
    "state": codec.decode_joint_state, "command": codec.decode_joint_state, "signals": codec.decode_joint_state,
    "reference": codec.decode_trajectory, "clock": codec.decode_clock}

_COUNTS = [0, 1, 2, 3, 4, 7, 8, 9, 23, 255, 2**16, 2**31 - 1, 2**31, 2**32 - 1]
MUTATION = st.one_of(
    st.tuples(st.just("flip"), st.integers(0, 4095), st.integers(0, 7)),
    st.tuples(st.just("byte"), st.integers(0, 4095), st.integers(0, 255)),
    st.tuples(st.just("u32"), st.integers(0, 4095), st.sampled_from(_COUNTS)),
    st.tuples(st.just("cut"), st.integers(0, 4095)),
    st.tuples(st.just("insert"), st.integers(0, 4095), st.binary(min_size=1, max_size=16)),
    st.tuples(st.just("delete"), st.integers(0, 4095), st.integers(1, 16)),
    st.tuples(st.just("append"), st.binary(min_size=1, max_size=64)),
    st.tuples(st.just("order")),
)


def mutate(data: bytes, mutations: list[tuple[Any, ...]]) -> bytes:
    out = bytearray(data)
    for m in mutations:
        at = m[1] % (len(out) + 1) if len(m) > 1 and isinstance(m[1], int) else 0
        kind = m[0]
        if kind == "flip" and out:
            out[at % len(out)] ^= 1 << m[2]
        elif kind == "byte" and out:
            out[at % len(out)] = m[2]
        elif kind == "u32":
            at -= at % 4  # where counts and lengths sit
            out[at:at + 4] = struct.pack("<I" if len(out) < 2 or out[1] else ">I", m[2])
        elif kind == "cut":
            del out[at:]
        elif kind == "insert":
            out[at:at] = m[2]
        elif kind == "delete":
            del out[at:at + m[2]]
        elif kind == "append":
            out += m[1]
        elif kind == "order":
            out[:] = _swap_order(bytes(out))
    return bytes(out)


PER_EXAMPLE = 4  # mutated messages per hypothesis example (its overhead is most of the time)


def examples(kind: str) -> st.SearchStrategy[tuple[list[bytes], list[bytes]]]:
    """(PER_EXAMPLE mutated good messages of `kind`, two of random bytes: bare, and behind
    a plain CDR header)."""
    mutated = st.builds(mutate, st.sampled_from(SEEDS[kind]), st.lists(MUTATION, min_size=1, max_size=6))
    with_header = st.builds(lambda b, order: bytes([0, order, 0, 0]) + b, st.binary(max_size=400),
                            st.sampled_from([0, 1]))
    return st.tuples(st.lists(mutated, min_size=PER_EXAMPLE, max_size=PER_EXAMPLE),
                     st.tuples(st.binary(max_size=400), with_header).map(list))


def _check_joint_state(got: Any) -> None:
    assert isinstance(got, codec.JointStateData)
    assert isinstance(got.stamp_ns, int) and all(isinstance(n, str) for n in got.name)
    for values in (got.position, got.velocity, got.effort):
        assert isinstance(values, tuple) and all(isinstance(v, float) for v in values)


def _check_trajectory(got: Any) -> None:
    assert isinstance(got, codec.TrajectoryData) and all(isinstance(n, str) for n in got.joint_names)
    n = len(got.positions)
    assert len(got.velocities) == len(got.accelerations) == len(got.time_from_start_ns) == n


def _check_clock(got: Any) -> None:
    assert isinstance(got, int)


CHECKS: dict[str, Callable[[Any], None]] = {"state": _check_joint_state, "command": _check_joint_state,
                                            "signals": _check_joint_state, "reference": _check_trajectory,
                                            "clock": _check_clock}


def _fuzz(kind: str) -> None:
    decode, check = DECODERS[kind], CHECKS[kind]
    cached = codec.JointStateDecoder()  # one decoder for everything: its name cache must never lie
    tally = {"mutated": 0, "random": 0, "refused": 0}

    def one(data: bytes) -> None:
        try:
            got = decode(data)
        except codec.CodecError as error:
            tally["refused"] += 1
            assert str(error)
            return
        check(got)
        if decode is codec.decode_joint_state:
            assert repr(cached(data)) == repr(codec.JointStateDecoder()(data)) == repr(got)

    @settings(SETTINGS, max_examples=-(-MESSAGES // PER_EXAMPLE))
    @given(examples(kind))
    def run(example: tuple[list[bytes], list[bytes]]) -> None:
        mutated, random_bytes = example
        for data in mutated:
            tally["mutated"] += 1
            one(data)
        for data in random_bytes:
            tally["random"] += 1
            one(data)

    t0 = time.perf_counter()
    run()
    elapsed = time.perf_counter() - t0
    print(f"\nfuzz {kind}: {tally['mutated']} mutated + {tally['random']} random messages, "
          f"{tally['refused']} refused, {elapsed:.1f} s")
    assert tally["mutated"] >= min(MESSAGES, 100)


@pytest.mark.slow   # in `make test` and `make soak`, not in the unit layer (`make test-fast`)
@pytest.mark.parametrize("kind", sorted(DECODERS))
def test_no_bytes_crash_a_decoder(kind):
    _fuzz(kind)


_names = st.lists(st.text(max_size=12), max_size=6)
_floats = st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=8)
_stamps = st.integers(-(2**31) * 10**9, 2**31 * 10**9 - 1)


def _same(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    return len(a) == len(b) and all(x == y or (math.isnan(x) and math.isnan(y)) for x, y in zip(a, b))


@pytest.mark.slow
@settings(max_examples=max(100, MESSAGES // 4), deadline=None, database=None)
@given(_stamps, _names, _floats, _floats, _floats)
def test_what_is_encoded_decodes_to_itself(stamp, names, position, velocity, effort):
    data = codec.encode_joint_state(stamp, names, position, velocity, effort)
    got = codec.decode_joint_state(data)
    assert got.stamp_ns == stamp and got.name == tuple(names)
    assert _same(got.position, tuple(position)) and _same(got.velocity, tuple(velocity))
    assert _same(got.effort, tuple(effort))
    n = min(len(position), len(velocity), len(effort))
    traj = codec.decode_trajectory(codec.encode_trajectory(stamp, "j", position[:n], velocity[:n], effort[:n], 2_500_000))
    assert traj.stamp_ns == stamp and _same(traj.positions, tuple(position[:n]))
    assert traj.time_from_start_ns == tuple(i * 2_500_000 for i in range(n))
    assert codec.decode_clock(codec.encode_clock(stamp)) == stamp
