"""The UDP drive protocol (loop/drive_protocol.py), the emulated drive's servo and watchdog
rules (loop/drive_emulator.py) and the UdpDrive backend against it over loopback sockets
(loop/udp_drive.py). No DDS."""
from __future__ import annotations

import math
import random
import socket
import struct
import threading
import time

import pytest

from neural_block_control.loop import drive_protocol as proto
from neural_block_control.loop.drive_emulator import DriveEmulator, Link, LinkFaults, serve
from neural_block_control.loop.udp_drive import UdpDrive
from sim_plant.params import ArmParams
from sim_plant.plant import ArmPlant

from ros_helpers import PAPER_FILES

P = 0.00025  # 4 kHz servo


def arm_params() -> ArmParams:
    from neural_block_control.params import files as cfg

    return ArmParams.from_parameters(cfg.for_node(cfg.load(PAPER_FILES[:1]), "plant_sim"))


def drive(**kw) -> DriveEmulator:
    params = arm_params()
    plant = ArmPlant(params, sample_time=P, substeps=1)
    return DriveEmulator(plant, [l.effort_limit for l in params.links], **kw)


def command(seq: int, tau=(1.0, -0.5), flags=proto.ENABLE, session=7, host_ns=123) -> bytes:
    return proto.encode_command(proto.Command(session, seq, host_ns, tuple(tau), flags))


# ------------------------------------------------------------------------------ protocol
def test_the_command_layout_is_the_documented_one():
    data = command(5, (1.5, -2.0), proto.ENABLE | proto.RESET, session=0xDEADBEEF, host_ns=42)
    assert len(data) == 24 + 8 * 2 == proto.command_size(2)
    assert data[:2] == b"ND" and data[2] == proto.VERSION and data[3] == proto.COMMAND
    assert data[4] == 2 and data[5] == proto.ENABLE | proto.RESET
    assert struct.unpack_from("<IIQ", data, 8) == (0xDEADBEEF, 5, 42)
    assert struct.unpack_from("<2d", data, 24) == (1.5, -2.0)
    assert proto.decode_command(data) == proto.Command(0xDEADBEEF, 5, 42, (1.5, -2.0), proto.ENABLE | proto.RESET)


def test_the_state_layout_round_trips():
    s = proto.State(proto.FAULT, 9, 2**32 - 1, 17, 3, 10**12, 55, (0.1, 0.2), (1.0, 2.0), (3.0, 4.0), (5.0, 6.0))
    data = proto.encode_state(s)
    assert len(data) == 40 + 32 * 2
    assert data[5] == proto.FAULT
    assert struct.unpack_from("<4d", data, 40) == (0.1, 1.0, 3.0, 5.0)  # joint 0: q, dq, tau, impulse
    assert proto.decode_state(data) == s


@pytest.mark.parametrize("mutate, what", [
    (lambda b: b"XX" + b[2:], "magic"),
    (lambda b: b[:2] + bytes([2]) + b[3:], "version"),
    (lambda b: b[:3] + bytes([proto.STATE]) + b[4:], "packet type"),
    (lambda b: b[:-1], "bytes for n"),
    (lambda b: b[:10], "shorter than a header"),
    (lambda b: b[:24] + struct.pack("<d", math.nan) + b[32:], "non-finite"),
])
def test_a_malformed_command_is_refused_with_its_reason(mutate, what):
    with pytest.raises(proto.ProtocolError, match=what):
        proto.decode_command(mutate(command(1)))


def test_sequence_numbers_compare_across_the_wrap():
    assert proto.newer(1, 0) and proto.newer(0, 2**32 - 1) and not proto.newer(5, 5)
    assert not proto.newer(2**32 - 1, 0) and not proto.newer(3, 4)


# ------------------------------------------------------------------------------ servo and watchdog
def test_the_drive_is_disabled_until_enabled_and_applies_the_newest_torque_clamped():
    d = drive()
    d.cycle()
    assert d.status == proto.DISABLED and d.applied == [0.0, 0.0]
    assert d.receive(command(1, (1.0, 1e6)))
    state = proto.decode_state(d.cycle())
    assert state.status == proto.ENABLED and state.ack == 1 and state.echo_host_time_ns == 123
    assert list(state.tau) == [1.0, d.limits[1]]
    assert state.impulse == pytest.approx((P * 1.0, P * d.limits[1]))


def test_an_out_of_order_command_is_ignored_and_a_new_session_starts_over():
    d = drive()
    assert d.receive(command(10, (1.0, 0.0)))
    assert not d.receive(command(9, (5.0, 0.0)))      # reordered: older
    assert not d.receive(command(10, (5.0, 0.0)))     # duplicate
    assert d.command == [1.0, 0.0] and d.counts["out_of_order"] == 2
    assert d.receive(command(0, (2.0, 0.0), session=8))  # a restarted host
    assert d.command == [2.0, 0.0] and d.counts["sessions"] == 2


def test_a_command_for_another_number_of_joints_is_refused():
    d = drive()
    assert not d.receive(proto.encode_command(proto.Command(1, 1, 0, (1.0, 2.0, 3.0))))
    assert d.counts["refused"] == 1 and d.status == proto.DISABLED


def test_the_watchdog_latches_braking_when_the_host_goes_silent_until_reset():
    d = drive(watchdog_s=0.005)   # 20 servo cycles
    d.plant.reset((0.0, 0.0), (1.0, -2.0))
    d.receive(command(1, (0.0, 0.0)))
    cycles = 0
    while d.status == proto.ENABLED:
        d.cycle()
        cycles += 1
    assert d.status == proto.FAULT and cycles == 22    # 21 cycles (5.25 ms) after the command: > 5 ms
    d.cycle()
    assert d.applied[0] < 0.0 < d.applied[1]          # braking: -Kd dq
    assert d.receive(command(2, (3.0, 3.0)))           # a command without RESET: still braking
    d.cycle()
    assert d.status == proto.FAULT and d.applied[0] != 3.0
    assert d.receive(command(3, (3.0, 3.0), proto.ENABLE | proto.RESET))
    d.cycle()
    assert d.status == proto.ENABLED and d.applied == [3.0, 3.0] and d.counts["watchdog_trips"] == 1


def test_a_disabled_drive_has_no_watchdog_to_trip():
    d = drive(watchdog_s=0.001)
    d.receive(command(1, (0.0, 0.0), flags=0))
    for _ in range(20):
        d.cycle()
    assert d.status == proto.DISABLED


def test_a_drive_with_holding_brakes_holds_the_arm_while_disabled():
    """An arm at rest off its hanging equilibrium: on its brakes at power-up, moving once
    enabled, and, disabled again, moving at zero torque for the brakes' closing time (20
    servo cycles of 0.25 ms for 5 ms), then held. Without holding brakes a disabled drive's
    arm falls at zero torque."""
    d = drive(holding_brake=True, brake_engage_time=0.005)
    d.plant.reset((0.6, 0.4), (0.0, 0.0))
    d.receive(command(1, (0.0, 0.0), flags=0))
    for _ in range(40):
        d.cycle()
    assert d.plant.measured()[0] == [0.6, 0.4] and d.braked_cycles == 40
    assert d.receive(command(2, (0.0, 0.0)))          # enabled: released
    for _ in range(40):
        d.cycle()
    assert d.braked_cycles == 40 and d.plant.measured()[1][0] < -0.01   # the shoulder swings down
    assert d.receive(command(3, (0.0, 0.0), flags=0))   # disabled: closing for 5 ms
    trace = []
    for _ in range(40):
        d.cycle()
        trace.append((d.braked_cycles, *d.plant.measured()))
    assert [braked for braked, _, _ in trace[:20]] == [40] * 20 and trace[19][2][0] != 0.0
    assert all(q == trace[20][1] and dq == [0.0, 0.0] for _, q, dq in trace[20:])
    free = drive()
    free.plant.reset((0.6, 0.4), (0.0, 0.0))
    free.receive(command(1, (0.0, 0.0), flags=0))
    for _ in range(40):
        free.cycle()
    assert free.braked_cycles == 0 and free.plant.measured()[0] != [0.6, 0.4]


def test_the_servo_cycle_integrates_like_the_plant_at_the_servo_period():
    d = drive()
    params = arm_params()
    reference = ArmPlant(params, sample_time=P, substeps=1)
    d.receive(command(1, (2.0, -1.0)))
    for _ in range(40):
        d.cycle()
        reference.step((2.0, -1.0))
    assert d.plant.measured() == reference.measured()


def test_an_encoder_fault_reports_nan_for_its_joint_from_its_time_on():
    """The drive reports the joint's position and velocity as NaN from the fault's time on its
    own clock; the other joint, the arm and the applied torques go on as before."""
    healthy, failing = drive(), drive(encoder_fault=(1, 10 * P))
    for d in (healthy, failing):
        d.receive(command(1, (2.0, -1.0)))
    for cycle in range(1, 21):
        good, bad = proto.decode_state(healthy.cycle()), proto.decode_state(failing.cycle())
        assert bad.q[0] == good.q[0] and bad.tau == good.tau and bad.impulse == good.impulse
        if cycle < 10:
            assert (bad.q, bad.dq) == (good.q, good.dq)
        else:
            assert math.isnan(bad.q[1]) and math.isnan(bad.dq[1]) and math.isfinite(good.q[1])
    assert failing.plant.measured() == healthy.plant.measured()
    with pytest.raises(ValueError, match="encoder_fault"):
        drive(encoder_fault=(2, 0.0))


@pytest.mark.parametrize(("fault", "offset", "reading"), [("encoder_glitch", 1.0, "q"),
                                                      ("velocity_glitch", 100.0, "dq")])
def test_a_glitch_reports_its_joint_off_for_a_while_then_as_before(fault, offset, reading):
    """The joint's position (encoder_glitch) or velocity (velocity_glitch) reads the offset
    more from the glitch's time for GLITCH_S (5 ms), the other as measured; the arm, and every
    state before and after, as the healthy drive's."""
    from neural_block_control.loop.drive_emulator import GLITCH_S

    other = "dq" if reading == "q" else "q"
    healthy, glitching = drive(), drive(**{fault: (1, 10 * P, offset)})
    for d in (healthy, glitching):
        d.receive(command(1, (2.0, -1.0)))
    off = []
    for cycle in range(1, 10 + round(GLITCH_S / P) + 10):
        good, bad = proto.decode_state(healthy.cycle()), proto.decode_state(glitching.cycle())
        read, expected = getattr(bad, reading), getattr(good, reading)
        assert read[0] == expected[0] and getattr(bad, other) == getattr(good, other) and bad.tau == good.tau
        if read[1] != expected[1]:
            assert read[1] == pytest.approx(expected[1] + offset)
            off.append(cycle)
    assert off == list(range(10, 10 + round(GLITCH_S / P)))
    assert glitching.plant.measured() == healthy.plant.measured()
    for bad_glitch in ((0, 0.0, math.inf), (2, 0.0, 1.0), (0, -1.0, 1.0)):
        with pytest.raises(ValueError, match=fault):
            drive(**{fault: bad_glitch})


def test_an_encoder_offset_reports_its_joint_off_all_along():
    """A mis-homed encoder: the joint reads the offset more in every state, its velocity and
    the arm itself as the healthy drive's."""
    healthy, offset = drive(), drive(encoder_offset=(1, 4.0))
    for d in (healthy, offset):
        d.receive(command(1, (2.0, -1.0)))
    for _ in range(20):
        good, bad = proto.decode_state(healthy.cycle()), proto.decode_state(offset.cycle())
        assert bad.q[0] == good.q[0] and bad.dq == good.dq and bad.tau == good.tau
        assert bad.q[1] == pytest.approx(good.q[1] + 4.0, abs=1e-12)
    assert offset.plant.measured() == healthy.plant.measured()
    with pytest.raises(ValueError, match="encoder_offset"):
        drive(encoder_offset=(1, math.nan))
    from neural_block_control.app.drive_emulator import encoder_offset

    assert encoder_offset(["elbow", "-0.5"], ("shoulder", "elbow")) == (1, -0.5)
    for bad, error in ((["wrist", "1"], "--encoder-offset 'wrist': not a joint"),
                       (["elbow", "far"], "number of radians"), (["elbow", "inf"], "finite")):
        with pytest.raises(ValueError, match=error):
            encoder_offset(bad, ("shoulder", "elbow"))


def test_an_inverted_encoder_reports_its_joint_negated_all_along():
    """An encoder wired the other way round: the joint's position and velocity negated in every
    state, the other joint, the torques and the arm itself as the healthy drive's."""
    healthy, inverted = drive(), drive(encoder_inverted=1)
    for d in (healthy, inverted):
        d.receive(command(1, (2.0, -1.0)))
    for _ in range(20):
        good, bad = proto.decode_state(healthy.cycle()), proto.decode_state(inverted.cycle())
        assert bad.q[0] == good.q[0] and bad.dq[0] == good.dq[0] and bad.tau == good.tau
        assert (bad.q[1], bad.dq[1]) == (-good.q[1], -good.dq[1]) and good.dq[1] != 0.0
    assert inverted.plant.measured() == healthy.plant.measured()
    with pytest.raises(ValueError, match="encoder_inverted"):
        drive(encoder_inverted=2)


def test_a_scaled_encoder_reports_its_joint_times_the_factor_all_along():
    """An encoder at the wrong scale (a gear ratio or a decoding off by 2): the joint's
    position and velocity times the factor, the rest as the healthy drive's."""
    healthy, scaled = drive(), drive(encoder_scale=(1, 0.5))
    for d in (healthy, scaled):
        d.receive(command(1, (2.0, -1.0)))
    for _ in range(20):
        good, bad = proto.decode_state(healthy.cycle()), proto.decode_state(scaled.cycle())
        assert bad.q[0] == good.q[0] and bad.dq[0] == good.dq[0] and bad.tau == good.tau
        assert (bad.q[1], bad.dq[1]) == (0.5 * good.q[1], 0.5 * good.dq[1]) and good.dq[1] != 0.0
    assert scaled.plant.measured() == healthy.plant.measured()
    for bad in ((1, 0.0), (1, math.inf), (2, 0.5)):
        with pytest.raises(ValueError, match="encoder_scale"):
            drive(encoder_scale=bad)
    from neural_block_control.app.drive_emulator import encoder_scale

    assert encoder_scale(None, ("shoulder", "elbow")) is None
    assert encoder_scale(["elbow", "0.5"], ("shoulder", "elbow")) == (1, 0.5)
    for bad, error in ((["wrist", "2"], "not a joint"), (["elbow", "half"], "must be a number"),
                       (["elbow", "0"], "finite and not 0"), (["elbow", "nan"], "finite and not 0")):
        with pytest.raises(ValueError, match=error):
            encoder_scale(bad, ("shoulder", "elbow"))


def test_the_emulators_encoder_fault_option_names_the_joint():
    from neural_block_control.app.drive_emulator import encoder_fault

    assert encoder_fault(None, ("shoulder", "elbow")) is None
    assert encoder_fault(["elbow", "1.5"], ("shoulder", "elbow")) == (1, 1.5)
    for bad, error in ((["wrist", "1"], "not a joint of this arm"), (["elbow", "soon"], "number of seconds"),
                       (["elbow", "-1"], ">= 0"), (["elbow", "nan"], ">= 0")):
        with pytest.raises(ValueError, match=error):
            encoder_fault(bad, ("shoulder", "elbow"))
    from neural_block_control.app.drive_emulator import encoder_glitch

    assert encoder_glitch(["elbow", "1.5", "-0.5"], ("shoulder", "elbow")) == (1, 1.5, -0.5)
    for bad, error in ((["wrist", "1", "1"], "--encoder-glitch 'wrist': not a joint"),
                       (["elbow", "1", "far"], "number of radians"), (["elbow", "1", "inf"], "finite")):
        with pytest.raises(ValueError, match=error):
            encoder_glitch(bad, ("shoulder", "elbow"))
    assert encoder_glitch(["elbow", "2", "100"], ("shoulder", "elbow"), "--velocity-glitch", "rad/s") == (1, 2.0, 100.0)
    with pytest.raises(ValueError, match="--velocity-glitch offset 'fast': must be a number of rad/s"):
        encoder_glitch(["elbow", "2", "fast"], ("shoulder", "elbow"), "--velocity-glitch", "rad/s")


def test_the_link_loses_and_delays_as_configured():
    link = Link(LinkFaults(loss=0.25, delay=0.001), random.Random(3))
    for i in range(4000):
        link.put(bytes([i % 256]), 0.0)
    assert 900 < link.lost < 1100
    assert link.due(0.0009) == [] and len(link.due(0.001)) == 4000 - link.lost
    with pytest.raises(ValueError):
        LinkFaults(loss=1.0)


# ------------------------------------------------------------------------------ over loopback
@pytest.fixture
def served():
    d = drive(watchdog_s=0.5)   # a loaded machine's sleeps overshoot
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    stop = threading.Event()
    result = {}
    thread = threading.Thread(target=lambda: result.update(serve(d, sock, stop=stop.is_set, log=lambda _t: None)))
    thread.start()
    try:
        yield d, sock.getsockname(), result
    finally:
        stop.set()
        thread.join(5)
        sock.close()


def _backend(address, **kw):
    """A UdpDrive on the served drive, and a wait for a condition that polls it (a loaded
    machine's sleeps overshoot: no timing is asserted)."""
    params = arm_params()
    backend = UdpDrive(params.joints, [l.effort_limit for l in params.links], 0.0025, address, state_timeout=2.0,
                       **kw)

    def wait_for(condition) -> None:
        deadline = time.monotonic() + 5.0
        while not condition() and time.monotonic() < deadline:
            time.sleep(0.01)
            backend.poll()

    return backend, wait_for


@pytest.mark.wallclock
@pytest.mark.slow   # waits on the wall clock for the served drive's watchdog (0.5 s)
def test_the_backend_reads_states_and_the_mean_torque_over_loopback(served):
    d, address, _ = served
    backend, wait_for = _backend(address)
    try:
        backend.connect(2.0)
        assert d.status == proto.DISABLED            # connecting does not enable the drive
        backend.read(0)
        backend.write(0, 1.0, 0.0)
        wait_for(lambda: backend.state.tau[0] == 1.0)
        backend.read(1)
        t1 = backend.state.drive_time_ns
        wait_for(lambda: backend.state.drive_time_ns > t1 + 10**7)
        sample = backend.read(2)                     # 1 N m held over the whole interval
        assert sample.effort[0] == pytest.approx(1.0, abs=1e-9) and sample.effort[1] == pytest.approx(0.0)
        # stamped with the drive's clock: the layer judges a position's step over the time between states
        assert sample.time == backend.state.drive_time_ns * 1e-9 and sample.time >= t1 * 1e-9 + 0.01
        assert backend.fault() == ""
        assert d.status == proto.ENABLED
        wait_for(lambda: backend.state.status == proto.FAULT)   # the host went silent: the drive brakes
        assert d.status == proto.FAULT and "watchdog" in backend.fault()
        backend.reset()
        backend.read(3)
        wait_for(lambda: backend.state.status == proto.ENABLED)
        assert d.status == proto.ENABLED and backend.fault() == ""
    finally:
        backend.close()


@pytest.mark.wallclock
@pytest.mark.slow   # waits on the wall clock for the served drive's watchdog (0.5 s)
def test_a_faulted_backend_falls_silent_so_the_drive_brakes_by_itself(served):
    """After on_fault() (the bridge lost the drive's states, or the drive latched) nothing is
    sent, not even the keep-alive: the drive's watchdog latches FAULT and it brakes from its
    own encoders. (Before, zero-torque keep-alives kept it enabled: an arm the bridge could not
    see was left undamped.) reset() sends again and clears the fault."""
    d, address, _ = served
    backend, wait_for = _backend(address)
    try:
        backend.connect(2.0)
        backend.write(0, 1.0, 0.0)
        wait_for(lambda: d.status == proto.ENABLED)
        backend.on_fault()
        sent = backend.counts["commands_sent"]
        for k in range(5):
            backend.read(k)
            backend.write(0, 0.0, 0.0)
        assert backend.counts["commands_sent"] == sent and backend.counts["commands_withheld"] == 10
        wait_for(lambda: d.status == proto.FAULT)
        assert d.status == proto.FAULT and d.counts["watchdog_trips"] == 1   # braking
        backend.reset()
        backend.read(21)
        wait_for(lambda: d.status == proto.ENABLED)
        assert d.status == proto.ENABLED and backend.counts["commands_sent"] > sent
    finally:
        backend.close()


@pytest.mark.wallclock
def test_an_impulse_counter_that_jumps_gives_the_last_servo_cycles_torque():
    """States from a socket of the test's own (a drive as the backend sees it): a mean torque
    from the impulses beyond a joint's effort limit (the counter jumped by 1 N m s over one
    servo cycle: 4000 N m) is not the sample's effort; the state's own torque is, counted."""
    params = arm_params()
    limits = [l.effort_limit for l in params.links]
    drive_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    drive_sock.bind(("127.0.0.1", 0))
    backend = UdpDrive(params.joints, limits, 0.0025, drive_sock.getsockname(), state_timeout=2.0)
    seq = 0

    def send(cycle: int, impulse: tuple[float, float]) -> None:
        nonlocal seq
        seq += 1
        drive_sock.sendto(proto.encode_state(proto.State(
            proto.ENABLED, backend.session, seq, 0, 0, cycle * 250_000, 0, (0.1, 0.2), (0.0, 0.0),
            (2.0, -1.0), impulse)), backend.sock.getsockname())

    def read(k: int):
        deadline = time.monotonic() + 5.0
        while backend.counts["states"] < seq and time.monotonic() < deadline:
            time.sleep(0.001)
            backend.poll()
        return backend.read(k)

    try:
        send(10, (0.0, 0.0))
        read(0)
        send(20, (2.0 * 10 * P, -1.0 * 10 * P))        # 2 and -1 N m over ten cycles
        assert read(1).effort == [pytest.approx(2.0), pytest.approx(-1.0)]
        send(21, (2.0 * 10 * P + 1.0, -1.0 * 11 * P))   # +1 N m s in one cycle: 4000 N m
        assert read(2).effort == [2.0, -1.0] and backend.counts["efforts_implausible"] == 1
    finally:
        backend.close()
        drive_sock.close()


def test_a_silent_drive_is_a_fault_of_the_backend():
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    backend = UdpDrive(("a", "b"), (1.0, 1.0), 0.0025, sink.getsockname(), state_timeout=0.01)
    try:
        assert "no state" in backend.fault()
        backend.state = proto.State(proto.ENABLED, backend.session, 1, 0, 0, 0, 0, (0, 0), (0, 0), (0, 0), (0, 0))
        backend.state_at = time.perf_counter() - 0.05
        assert "no state from the drive for" in backend.fault()
    finally:
        backend.close()
        sink.close()


@pytest.mark.wallclock
def test_a_backend_for_an_arm_with_brakes_disables_the_drive_while_the_bridge_is_braked(served):
    """drive.holding_brake: the bridge's brake demand (disarmed, armed and waiting, stopped)
    takes ENABLE off every command, keep-alives too, so the drive disables and its brakes
    close; released, the first commands enable it at once. (Before, and still without holding
    brakes, a disarmed bridge kept the drive enabled at zero torque: a geared vertical arm
    fell instead of being held.)"""
    d, address, _ = served
    backend, wait_for = _backend(address, holding_brake=True)
    try:
        backend.connect(2.0)
        backend.brake(False, 0.0)                     # active
        backend.write(0, 1.0, 0.0)
        wait_for(lambda: d.status == proto.ENABLED)
        backend.brake(True, 0.01)                     # disarmed: zero torque and the brakes
        backend.write(0, 0.0, 0.01)
        for k in range(3):
            backend.read(k)
        wait_for(lambda: d.status == proto.DISABLED)
        assert d.status == proto.DISABLED and not backend.flags & proto.ENABLE
        backend.brake(False, 0.02)                    # active again: enabled at once
        wait_for(lambda: d.status == proto.ENABLED)
        assert d.status == proto.ENABLED
    finally:
        backend.close()
    plain, wait_for = _backend(address)               # no holding brakes: brake() changes nothing
    try:
        plain.connect(2.0)
        plain.brake(True, 0.0)
        plain.read(0)
        wait_for(lambda: d.status == proto.ENABLED)
        assert d.status == proto.ENABLED and plain.flags & proto.ENABLE
    finally:
        plain.close()


@pytest.mark.wallclock
def test_a_bridge_over_a_drive_with_brakes_ends_its_damping_on_them(served):
    """The layer learns of the brakes from its backend (loop/bridge.py): over a drive with
    holding brakes, damping ends in stopped after safety.brake_after, so the drive disables and
    brakes; without, the layer damps until the arm is still."""
    from neural_block_control.loop.bridge import BridgeCore
    from neural_block_control.loop.safety import SafetyConfig

    _, address, _ = served
    for holding_brake in (True, False):
        backend, _ = _backend(address, holding_brake=holding_brake)
        try:
            config = SafetyConfig(joints=backend.joints, effort_limit=backend.effort_limits, sample_time=0.0025)
            core = BridgeCore(backend, config, realtime=True)
            assert core.safety.config.holding_brake is holding_brake
        finally:
            backend.close()
