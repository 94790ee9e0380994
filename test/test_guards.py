"""The guards of docs/robustness.md (core/guards.py and their wiring in the controllers and
the parameters), in the unit layer: plausibility tables, the recovery ramp and blend, the
covariance cap, the divergence monitor and latch, where the limits come from."""
from __future__ import annotations

import math

import pytest

from neural_block_control.core import guards
from neural_block_control.core.ekf import EKFSettings, EKFTrainer
from neural_block_control.core.guards import (
    DivergenceMonitor,
    DivergenceSettings,
    GuardSettings,
    InputLimits,
    JointLimits,
    Plausibility,
    RecoveryRamp,
    ReferenceBlend,
)
from neural_block_control.params import factory
from neural_block_control.params.experiment import compose, controller_node
from neural_block_control.params.schema import validate
from walk_helpers import hostile_value

T = 0.0025
LIMITS = InputLimits(JointLimits(-1.0, 2.0, 10.0), position_margin=0.1, velocity_margin=0.5, jump_margin=0.01)
STEP = 15.0 * T + 0.01   # the largest jump in one sample: 1.5 x 10 rad/s over T, and the margin


def _plausibility(previous: tuple[int, float, float] | None = None) -> Plausibility:
    p = Plausibility(LIMITS, T)
    if previous is not None:
        p.accept(previous[1], previous[2], previous[0])
    return p


@pytest.mark.parametrize("q,dq,check_dq,previous,k,expected", [
    (0.5, 0.0, True, None, 0, None),
    (2.1, 0.0, True, None, 0, None),                       # within the margin
    (2.1000001, 0.0, True, None, 0, guards.POSITION),
    (-1.2, 0.0, True, None, 0, guards.POSITION),
    (100.0, 0.0, True, None, 0, guards.POSITION),
    (1e300, 0.0, True, None, 0, guards.POSITION),
    (0.5, 15.0, True, None, 0, None),                      # 1.5 x the limit
    (0.5, -15.1, True, None, 0, guards.VELOCITY),
    (0.5, 1e4, False, None, 0, None),                      # a velocity the law does not use
    (0.5, 0.0, True, (9, 0.5 - 0.99 * STEP, 0.0), 10, None),
    (0.5, 0.0, True, (9, 0.5 - 1.01 * STEP, 0.0), 10, guards.JUMP),
    (0.5, 0.0, True, (5, 0.5 - 5.0 * STEP, 0.0), 10, guards.JUMP),
    (0.5, 0.0, True, (5, 0.5 + 4.9 * 15.0 * T, 0.0), 10, None),   # five samples since: five steps
])
def test_a_state_is_plausible_within_range_velocity_and_jump(q, dq, check_dq, previous, k, expected):
    result = _plausibility(previous).state(q, dq, check_dq, k)
    assert (result[0] if result else None) == expected, result


@pytest.mark.parametrize("preview,previous,k,expected", [
    ([0.5, 0.51, 0.52], None, 0, None),
    ([0.5, 2.2, 0.52], None, 0, guards.REFERENCE_POSITION),
    ([0.5, 0.5 + 1.01 * STEP, 0.5 + 1.01 * STEP], None, 0, guards.REFERENCE_VELOCITY),
    ([0.5, 0.5, 0.5 - 1.01 * STEP], None, 0, guards.REFERENCE_VELOCITY),
    ([0.5, 0.5, 0.5], (9, 0.0, 0.5 - 1.01 * STEP), 10, guards.REFERENCE_JUMP),
    ([0.5, 0.5, 0.5], (9, 0.0, 0.5 - 0.99 * STEP), 10, None),
])
def test_a_reference_window_is_plausible_as_a_state_is(preview, previous, k, expected):
    result = _plausibility(previous).reference(preview, k)
    assert (result[0] if result else None) == expected, result
    if result:
        assert result[1].startswith("reference")  # its message names the reference


def test_a_continuous_joint_has_no_position_bound_but_keeps_its_velocity_checks():
    p = Plausibility(InputLimits(JointLimits(-math.inf, math.inf, 10.0)), T)
    assert p.state(1e6, 0.0, True, 0) is None
    assert p.state(0.0, 1e3, True, 0)[0] == guards.VELOCITY


@pytest.mark.parametrize("lower,upper,velocity", [(1.0, 1.0, 1.0), (0.0, 1.0, 0.0), (math.nan, 1.0, 1.0),
                                                  (0.0, 1.0, math.inf)])
def test_joint_limits_must_make_sense(lower, upper, velocity):
    with pytest.raises(ValueError):
        JointLimits(lower, upper, velocity)


def test_the_ramp_bounds_the_rate_and_releases_at_the_law():
    ramp = RecoveryRamp(0.02, 15.0, T)
    assert ramp.rate == pytest.approx(1.875)
    assert ramp(7.0) == 7.0 and not ramp.active          # not armed: the law's torque
    ramp.arm(0.0)
    out = [ramp(5.0) for _ in range(4)]
    assert out == [1.875, 3.75, 5.0, 5.0] and not ramp.active
    ramp.arm(15.0)
    assert ramp(-15.0) == 15.0 - 1.875                   # towards the law's, whatever the sign
    no_ramp = RecoveryRamp(0.0, 15.0, T)
    no_ramp.arm(0.0)
    assert no_ramp(15.0) == 15.0 and not no_ramp.active


def test_the_blend_starts_at_the_joint_and_joins_the_reference():
    blend = ReferenceBlend(0.5, 0.01, 10.0, T)
    blend.start(100, 0.005, 0.0)
    assert not blend.active                               # within blend_error: no blend
    blend.start(100, -2.0, 1.5)
    n = round(4.0 * 2.0 / 10.0 / T)                       # 0.8 s: a quarter of the velocity limit
    assert blend.offset(100) == -2.0
    assert (blend.offset(101) - blend.offset(100)) / T == pytest.approx(1.5, rel=0.02)
    assert blend.offset(100 + n) == 0.0 and abs(blend.offset(100 + n - 1)) < 1e-4
    preview = blend.apply(100, [1.0, 1.1, 1.2])
    assert preview[0] == -1.0 and preview[1] == pytest.approx(1.1 + blend.offset(101))
    assert blend.apply(100 + n, [1.0, 1.1, 1.2]) == [1.0, 1.1, 1.2] and not blend.active


def test_the_covariance_cap_keeps_p_symmetric_positive_definite_and_bounded():
    ekf = EKFTrainer(EKFSettings(p0=100.0, q=50.0, r=0.01), [0.0, 0.0, 0.0])
    for _ in range(1000):  # at rest at q = 0 the regressor is zero: P grows by q a sample
        ekf.update([0.0, 0.0, 0.0], 0.0)
        ekf.cap_covariance(1000.0)
    assert ekf.max_variance() == 1000.0
    ekf.update([0.3, -0.2, 0.1], 0.1)
    ekf.P[0][1] = ekf.P[1][0] = 0.9 * math.sqrt(ekf.P[0][0] * ekf.P[1][1])
    for _ in range(50):
        ekf.update([0.0, 0.0, 0.0], 0.0)
    before = [row[:] for row in ekf.P]
    assert ekf.cap_covariance(1000.0) > 1000.0   # the largest variance before the cap
    P = ekf.P
    assert all(P[i][i] <= 1000.0 for i in range(3)) and all(P[i][j] == P[j][i] for i in range(3) for j in range(3))
    import numpy as np

    assert np.linalg.eigvalsh(np.array(P)).min() > 0.0
    # a congruence: the correlation of a pair is kept
    assert P[0][1] / math.sqrt(P[0][0] * P[1][1]) == pytest.approx(
        before[0][1] / math.sqrt(before[0][0] * before[1][1]), rel=1e-12)
    small = EKFTrainer(EKFSettings(p0=1.0, q=1e-3, r=1.0), [0.0])
    assert small.cap_covariance(10.0) == 1.0 and small.P == [[1.0]]


SETTINGS = DivergenceSettings(weight_max=1e3, position_error_max=0.01, velocity_error_max=2.0,
                              error_time=10 * T, saturation_time=100 * T)


@pytest.mark.parametrize("samples,expected,at", [
    ([(0.0, 0.0, False, [1e3])] * 5, 0, None),
    ([(0.0, 0.0, False, [1e3 + 1])], guards.WEIGHTS, 0),
    ([(0.0, 0.0, False, [math.nan])], guards.WEIGHTS, 0),
    ([(0.02, 0.0, False, [1.0])] * 12, guards.IDENTIFICATION_ERROR, 9),
    ([(0.02, 0.0, False, [1.0])] * 9 + [(0.0, 0.0, False, [1.0])] + [(0.02, 0.0, False, [1.0])] * 9, 0, None),
    ([(0.02, 0.0, False, [1.0])] * 5 + [(math.nan, math.nan, False, [1.0])] * 3
     + [(0.02, 0.0, False, [1.0])] * 5, guards.IDENTIFICATION_ERROR, 12),  # NaN holds the count
    ([(0.0, -3.0, False, [1.0])] * 10, guards.VELOCITY_IDENTIFICATION_ERROR, 9),
    ([(0.0, 0.0, True, [1.0])] * 100, guards.SATURATION, 99),
    # a swing between the bounds (one unsaturated sample) is no break ...
    ([(0.0, 0.0, True, [1.0])] * 60 + [(0.0, 0.0, False, [1.0])] + [(0.0, 0.0, True, [1.0])] * 44,
     guards.SATURATION, 104),
    # ... an episode with a quarter of its length unsaturated after it is (the 2 kg payload)
    ([(0.0, 0.0, True, [1.0])] * 80 + [(0.0, 0.0, False, [1.0])] * 20 + [(0.0, 0.0, True, [1.0])] * 99, 0, None),
])
def test_the_divergence_monitor_flags_persistent_symptoms_only(samples, expected, at):
    monitor = DivergenceMonitor(SETTINGS, T)
    result = [monitor.observe(*s)[0] for s in samples]
    flagged = [i for i, cause in enumerate(result) if cause]
    assert (result[flagged[0]] if flagged else 0) == expected
    assert (flagged[0] if flagged else None) == at


def _elbow(**overrides):
    exp = compose("paper", "neural", overrides=[f"elbow_controller.{k}={v}" for k, v in overrides.items()])
    c = factory.joint_controller(exp.controllers["elbow"], controller_node("elbow"))
    c.reset(0.0, 0.0)
    return c


REFERENCE = [0.0, 0.0, 0.0]


@pytest.mark.parametrize("q,dq,preview,kind,text", [
    (100.0, 0.0, REFERENCE, "position", "position 100.0 rad outside [-6.38319, 6.38319]"),
    (1e300, 0.0, REFERENCE, "position", "outside"),
    (0.0, 1e4, REFERENCE, "velocity", "velocity 10000.0 rad/s beyond 15"),
    (0.2, 0.0, REFERENCE, "jump", "position jumped +0.2 rad in 1 sample(s)"),
    (math.nan, 0.0, REFERENCE, "non_finite", "non-finite state q = nan"),
    (0.0, 0.0, [0.0, 7.0, 0.0], "reference_position", "reference x_d(k+1) = 7.0 rad outside"),
    (0.0, 0.0, [0.0, 0.0, 0.1], "reference_velocity", "reference moves +0.1 rad from x_d(k+1) to x_d(k+2)"),
    (0.0, 0.0, [0.2, 0.2, 0.2], "reference_jump", "reference x_d(k) jumped +0.2 rad in 1 sample(s)"),
    (0.0, 0.0, [0.0, math.inf, 0.0], "reference_non_finite", "non-finite reference"),
    (0.0, 0.0, [0.0, 0.0], "reference_short", "no reference window"),
])
def test_an_implausible_sample_is_refused_counted_and_never_trained_on(q, dq, preview, kind, text):
    c = _elbow()
    c.step(0.0, 0.0, REFERENCE, 0.0, 0)
    weights, P = list(c.identifier.w1 + c.identifier.w2), [row[:] for row in c.identifier.ekf2.P]
    bad = c.step(q, dq, preview, 0.0, 1)
    assert bad.refused and bad.effort == 0.0 and c.refused == 1 and c.refusals == {kind: 1}
    assert text in c.last_refusal, c.last_refusal
    values = bad.signal_dict(c.signal_names)
    assert guards.REFUSAL_NAMES[int(values["guard_reason"])] == kind and values["guard_refused"] == 1.0
    assert list(c.identifier.w1 + c.identifier.w2) == weights and c.identifier.ekf2.P == P
    good = c.step(0.0, 0.0, REFERENCE, 0.0, 2)  # the next good sample: a gap, stepped across
    assert not good.refused and c.gaps == 1


def _after_a_refused_sample(controller: str, applied_after: float) -> tuple[list[float], int]:
    """The elbow's commands on a slow sine, each state reporting the previous command as
    applied (as a plant echoes it), a NaN state at sample 50 (refused: a recovery follows),
    and `applied_after` reported with the state after it; (the commands, applied_ignored)."""
    exp = compose("paper", controller)
    c = factory.joint_controller(exp.controllers["elbow"], controller_node("elbow"))
    c.reset(0.0, 0.0)
    efforts, last = [], 0.0
    for k in range(120):
        q, dq = 0.05 * math.sin(2.0 * math.pi * k * T), 0.1 * math.pi * math.cos(2.0 * math.pi * k * T)
        preview = [0.05 * math.sin(2.0 * math.pi * (k + i) * T) + 0.001 for i in range(c.preview_points)]
        applied = applied_after if k == 51 else last
        command = c.step(math.nan if k == 50 else q, dq, preview, applied, k)
        efforts.append(command.effort)
        last = command.effort
    return efforts, c.applied_ignored


@pytest.mark.parametrize("controller", ["neural", "pid"])
@pytest.mark.parametrize("garbled", [1e300, -1e6, 20.0])
def test_an_applied_effort_beyond_tau_max_is_taken_as_unknown(controller, garbled):
    """A state whose applied effort is beyond +-tau_max (15 N m at the elbow), at the start of
    a recovery: the commands are those of a state that reports none (NaN), every one within
    +-tau_max, and it is counted. (Before, the recovery ramp started from it: the first command
    was the garbled value itself, 1e300, which the plant clamps to full torque.)"""
    unknown, ignored = _after_a_refused_sample(controller, math.nan)
    got, counted = _after_a_refused_sample(controller, garbled)
    assert got == unknown and (ignored, counted) == (0, 1)
    assert all(abs(e) <= 15.0 for e in got) and got[50] == 0.0 and any(e != 0.0 for e in got[51:])


def test_any_sequence_of_inputs_gives_a_bounded_command_and_never_raises():
    """Seeded random walks of a joint controller's inputs (states with NaN, infinite and
    far-out values, jumps, short or garbled reference windows, applied efforts of any value,
    sample indices that repeat, go back or skip, suspend, resume and reset): every command is
    finite and within +-tau_max, zero when refused, and no call raises. (Before: commands of
    1e300 from a garbled applied effort, and a ZeroDivisionError when a recovery met a sample
    index that had not advanced.)"""
    import random

    from neural_block_control.core.references import PreviewWindow

    for controller in ("neural", "pid"):
        exp = compose("paper", controller)
        for joint in exp.joints:
            for seed in range(6):
                rng = random.Random(seed)
                c = factory.joint_controller(exp.controllers[joint], controller_node(joint))
                window = PreviewWindow(factory.reference(exp.references[joint]), T, c.preview_points)
                c.reset(0.0, 0.0)
                q, k = 0.0, 0
                for _ in range(300):
                    op = rng.random()
                    if op < 0.01:
                        c.suspend("a random walk")
                    elif op < 0.03:
                        c.resume()
                    elif op < 0.035:
                        c.reset(hostile_value(rng, 1.0), hostile_value(rng, 1.0))
                    else:
                        k += rng.choice((1, 1, 1, 1, 2, 0, -1, 50))
                        preview = list(window(max(k, 0))) if rng.random() < 0.9 else \
                            [hostile_value(rng, 2.0) for _ in range(rng.randrange(0, 6))]
                        q = q + rng.uniform(-0.01, 0.01) if rng.random() < 0.9 else 0.0
                        measured = q if rng.random() < 0.9 else hostile_value(rng, 3.0)
                        applied = hostile_value(rng, 200.0) if rng.random() < 0.3 else rng.uniform(-c.tau_max, c.tau_max)
                        command = c.step(measured, hostile_value(rng, 1.0), preview, applied, k)
                        where = f"{controller} {joint} seed {seed} sample {k}: {command.effort!r}"
                        assert math.isfinite(command.effort) and abs(command.effort) <= c.tau_max, where
                        assert command.effort == 0.0 or not command.refused, where


def test_a_glitch_in_the_first_state_is_not_started_from():
    c = _elbow()
    c.reset(100.0, 0.0)  # the first state the node receives is the glitch
    assert c.step(100.0, 0.0, REFERENCE, 0.0, 0).refused
    c.step(0.5, 0.0, [0.5, 0.5, 0.5], 0.0, 1)
    assert c.identifier.x1 == pytest.approx(0.5, abs=1e-3)  # the identifier starts at the good one


def test_without_limits_a_controller_does_not_start(tmp_path):
    exp = compose("paper", "neural")
    values = dict(exp.controllers["elbow"], urdf_file="")
    with pytest.raises(ValueError, match="no limits of joint 'elbow': set position_limits and velocity_limit"):
        factory.joint_controller(values, "elbow_controller")
    values["position_limits"] = [-1.0, 1.0]
    with pytest.raises(ValueError, match="set velocity_limit, or urdf_file"):
        factory.joint_controller(values, "elbow_controller")
    values["velocity_limit"] = 3.0
    limits = factory.joint_controller(values, "elbow_controller").guards.inputs.limits
    assert (limits.lower, limits.upper, limits.velocity) == (-1.0, 1.0, 3.0)
    with pytest.raises(ValueError, match=r"position_limits: \[1.0\] must be \[lower, upper\]"):
        factory.joint_controller(dict(values, position_limits=[1.0]), "elbow_controller")
    with pytest.raises(ValueError, match="need lower < upper"):
        factory.joint_controller(dict(values, position_limits=[1.0, -1.0]), "elbow_controller")


URDF = """<robot name="r">
  <joint name="a" type="revolute"><limit lower="-1.5" upper="1.25" effort="3" velocity="2.5"/></joint>
  <joint name="b" type="continuous"><limit effort="3" velocity="4"/></joint>
  <joint name="c" type="revolute"><limit effort="3" velocity="4"/></joint>
  <joint name="d" type="revolute"/>
</robot>"""


@pytest.mark.parametrize("joint,expected", [
    ("a", (-1.5, 1.25, 2.5)), ("b", (-math.inf, math.inf, 4.0)),
    ("c", "needs <limit lower=... upper=...>"), ("d", "no <limit velocity=...>"), ("e", "has no joint 'e'"),
])
def test_limits_are_read_from_the_urdf(tmp_path, joint, expected):
    path = tmp_path / "r.urdf"
    path.write_text(URDF)
    if isinstance(expected, str):
        with pytest.raises(ValueError, match=expected):
            factory.urdf_joint_limits(str(path), joint)
    else:
        limits = factory.urdf_joint_limits(str(path), joint)
        assert (limits.lower, limits.upper, limits.velocity) == expected


def test_the_shipped_robot_gives_every_controller_its_urdf_limits(repo_root):
    for controller in ("neural", "pid", "neural_bias"):
        exp = compose("paper", controller)
        for joint in exp.joints:
            limits = factory.joint_controller(exp.controllers[joint], joint).guards.inputs.limits
            assert (limits.lower, limits.upper, limits.velocity) == (-2 * math.pi, 2 * math.pi, 10.0)


def test_compose_fills_the_limits_from_the_robot_when_no_file_sets_them(tmp_path, repo_root):
    """A robot file without the controllers' urdf_file entries (e.g. one of another robot):
    the controllers read the plant's URDF, and the nodes of a run get it in parameters.yaml."""
    text = (repo_root / "config/robots/itl_2dof.yaml").read_text().split("shoulder_controller:")[0]
    assert "urdf_file: itl_2dof.urdf" in text and "elbow_controller" not in text
    robot = tmp_path / "robot.yaml"
    robot.write_text(text)
    exp = compose("paper", "neural", plant=str(robot))
    for values in (exp.controllers["elbow"], exp.params["elbow_controller"]):
        assert values["position_limits"] == [-2 * math.pi, 2 * math.pi] and values["velocity_limit"] == 10.0
    own = compose("paper", "neural", plant=str(robot),
                  overrides=["elbow_controller.position_limits=[-1.0, 3.5]", "elbow_controller.velocity_limit=4.0"])
    assert own.controllers["elbow"]["urdf_file"] == ""   # a file that sets them wins
    limits = factory.joint_controller(own.controllers["elbow"], "elbow").guards.inputs.limits
    assert (limits.lower, limits.upper, limits.velocity) == (-1.0, 3.5, 4.0)


def test_a_robot_from_its_urdf_gives_its_limits_with_the_overlay():
    """The double pendulum's URDF has no limits (all zero); its robot file's overlay gives
    them, as the plant has them: the controllers get those."""
    exp = compose("paper", "neural", plant="double_pendulum")
    limits = factory.joint_controller(exp.controllers["joint1"], "joint1_controller").guards.inputs.limits
    assert (limits.lower, limits.upper, limits.velocity) == pytest.approx((math.pi / 2, 3 * math.pi / 2, 4.8))
    assert exp.params["joint1_controller"]["velocity_limit"] == 4.8


def test_a_continuous_joint_is_declared_unbounded_not_left_unguarded():
    exp = compose("paper", "neural")
    values = dict(exp.controllers["elbow"], urdf_file="", position_limits=[], velocity_limit=3.0)
    values["guard.position_unbounded"] = True
    limits = factory.joint_controller(values, "elbow_controller").guards.inputs.limits
    assert (limits.lower, limits.upper, limits.velocity) == (-math.inf, math.inf, 3.0)
    with pytest.raises(ValueError, match="contradict"):
        factory.joint_controller(dict(values, position_limits=[-1.0, 1.0]), "elbow_controller")


def test_the_guard_parameters_are_declared_with_ranges():
    for key, bad in (("recovery.ramp_time", -1.0), ("divergence.covariance_time", 0.0),
                     ("velocity_limit", -1.0), ("divergence.latch_resets", -1), ("guard.jump_margin", -0.1)):
        with pytest.raises(ValueError, match=key.replace(".", r"\.")):
            validate("joint_controller", {key: bad}, node="elbow_controller")


def test_a_divergence_resets_the_identifier_to_its_initial_weights_and_covariances():
    c = _elbow(**{"divergence.weight_max": 1500.0})
    ident = c.identifier
    ident.ekf2.weights = [2000.0, 1000.0]       # a weight beyond the bound (say, after a bad stretch)
    ident.ekf2.P[0][0] = 5e6
    command = c.step(0.0, 0.0, REFERENCE, 0.0, 0)
    values = command.signal_dict(c.signal_names)
    assert values["divergence"] == guards.WEIGHTS and values["divergence_resets"] == 1.0
    assert ident.w1 == [1000.0] and ident.w2 == [0.0, 1000.0] and ident.ekf2.max_variance() == 900000.0
    assert c.divergences == {"weights": 1} and "a weight reached 2000" in c.last_divergence
    assert command.effort == 0.0            # the applied torque held on the flagged sample
    follow = c.step(0.0, 0.0, REFERENCE, 0.0, 1)
    assert follow.signal_dict(c.signal_names)["ramp_active"] == 0.0 or abs(follow.effort) <= 1.875


def test_flags_that_recur_latch_the_controller_until_it_is_restarted():
    c = _elbow(**{"divergence.weight_max": 1500.0, "divergence.latch_resets": 2, "divergence.latch_window": 1.0})
    for k in (0, 100):  # two flags within 1 s
        c.identifier.ekf2.weights = [2000.0, 1000.0]
        c.step(0.0, 0.0, REFERENCE, 0.0, k)
    assert c.latched.startswith("latched after 2 divergence resets within 1 s")
    latched = c.step(0.0, 0.0, REFERENCE, 0.0, 101)
    assert latched.refused and latched.effort == 0.0 and c.refusals == {"latched": 1}
    c.reset(0.0, 0.0)
    assert not c.step(0.0, 0.0, REFERENCE, 0.0, 0).refused


def test_flags_further_apart_than_the_window_do_not_latch():
    c = _elbow(**{"divergence.weight_max": 1500.0, "divergence.latch_resets": 2, "divergence.latch_window": 1.0})
    for k in (0, 401):
        c.identifier.ekf2.weights = [2000.0, 1000.0]
        c.step(0.0, 0.0, REFERENCE, 0.0, k)
    assert c.divergence_resets == 2 and not c.latched


def test_at_rest_at_q_0_the_block_2_covariance_is_capped():
    c = _elbow(**{"divergence.covariance_time": 1.0})
    for k in range(2000):  # 5 s at rest, the reference at rest too: nothing to learn
        c.step(0.0, 0.0, REFERENCE, 0.0, k)
    # without the cap: 900000 + 2000 x 50 (block 2's q); with it, 1 s of that growth
    assert c.identifier.ekf2.max_variance() == pytest.approx(900000.0 + 400 * 50.0)
    assert c.covariance_caps > 0 and c.divergence_resets == 0


def test_without_guard_settings_a_controller_checks_finiteness_only():
    c = _elbow()
    c.configure_guards(GuardSettings(), T)
    assert not c.step(100.0, 0.0, REFERENCE, 0.0, 0).refused
    assert c.step(math.nan, 0.0, REFERENCE, 0.0, 1).refused


@pytest.mark.slow
@pytest.mark.parametrize("controller,scenario", [("neural", "nominal"), ("neural", "quantized"),
                                                 ("neural", "payload_2kg"), ("neural_bias", "quantized"),
                                                 ("pid", "payload_2kg")])
def test_the_guards_change_nothing_on_good_data(controller, scenario):
    """The fault-free runs of the README, with and without the guards: the same to the bit
    (the 2 kg payload saturates the elbow for 12 % of the run, the quantized neural_bias
    chatters against its bounds: neither may trip a guard)."""
    import numpy as np

    from neural_block_control.app.fault_probe import Loop

    exp = compose("paper", controller, scenarios=[scenario])
    guarded, bare = Loop(exp).run(exp.steps), Loop(exp, guarded=False).run(exp.steps)
    np.testing.assert_array_equal(guarded.effort, bare.effort)
    assert not guarded.refused.any() and not guarded.divergence.any()


@pytest.mark.slow
def test_the_fault_probe_meets_its_targets():
    """docs/robustness.md: after a single 100 rad glitch no sample at the limit because of it
    and the error back within 20 ms; states that do not respond flagged and reset within 1 s."""
    from neural_block_control.app.fault_probe import FAULTS, Probe, _unresponsive

    exp = compose("paper", "neural")
    probe = Probe(exp, guarded=True)
    glitch = next(f for f in FAULTS if f.name == "glitch_100rad").run(probe)
    assert glitch["at_limit"] == glitch["at_limit_fault_free"] == 0
    assert glitch["returned_ms"] <= 20.0
    before = next(f for f in FAULTS if f.name == "glitch_100rad").run(Probe(exp, guarded=False))
    assert before["at_limit"] > 100   # what the probe is there to see
    for source in ("rest", "swinging"):
        stuck = _unresponsive(source, 5.0)(probe)
        assert stuck["first_flag_s"] <= 1.0 and stuck["resets"] >= 1 and stuck["latched_s"] < 5.0


def test_under_a_delay_the_ramped_torque_is_the_one_the_history_holds():
    """The delay-aware law remembers the commands sent (docs/delay.md): while the ramp bounds
    the law's torque, the history holds the torque really sent, not the law's."""
    exp = compose("paper", "neural_delay", scenarios=["delay_one_sample"])
    c = factory.joint_controller(exp.controllers["elbow"], controller_node("elbow"))
    c.reset(0.0, 0.0)
    preview = [0.0] * c.preview_points
    c.step(0.0, 0.0, preview, 0.0, 0)
    assert c.step(math.nan, 0.0, preview, 0.0, 1).refused
    far = [0.005 * (i + 1) for i in range(c.preview_points)]   # the reference moved on meanwhile
    command = c.step(0.0, 0.0, far, 0.0, 2)
    values = command.signal_dict(c.signal_names)
    assert values["ramp_active"] == 1.0 and abs(command.effort) <= 1.875 < abs(values["effort_law"])
    assert c.history.before(1) == command.effort
