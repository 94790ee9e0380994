"""The equations of the paper against hand-computed values, and the properties they promise."""
from __future__ import annotations

import math
import random

import pytest

from neural_block_control.core.activation import make_activation
from neural_block_control.core.block_control import BlockGains, block_control
from neural_block_control.core.ekf import EKFSettings, EKFTrainer
from neural_block_control.core.identifier import IdentifierSettings, RHONNIdentifier
from neural_block_control.core.regressor import Regressor, parse_term

T = 0.0025


def test_activations_by_hand():
    logistic = make_activation("logistic", 2.0)
    assert logistic(0.0) == 0.5
    assert logistic(0.3) == pytest.approx(1.0 / (1.0 + math.exp(-0.6)), abs=1e-15)
    assert logistic(-1e6) == 0.0  # no overflow
    tanh = make_activation("tanh", 0.5)
    assert tanh(0.4) == pytest.approx(math.tanh(0.2), abs=1e-15)
    with pytest.raises(ValueError, match="beta"):
        make_activation("tanh", 0.0)
    with pytest.raises(ValueError, match="relu"):
        make_activation("relu", 1.0)


def test_regressor_terms_and_their_errors():
    z = Regressor.parse(["1", "S(chi1)", "S(chi1)^2*S(chi2)", "S(chi2)^3"], block=2)
    assert z((0.5, 2.0)) == [1.0, 0.5, 0.5, 8.0]
    assert Regressor.parse(["S(chi1)", "S(chi2)"], block=2)((0.25, 0.75)) == [0.25, 0.75]
    with pytest.raises(ValueError, match="block 1 may only use chi1"):
        parse_term("S(chi2)", block=1)
    with pytest.raises(ValueError, match="each factor"):
        parse_term("chi1", block=1)
    with pytest.raises(ValueError, match="repeated"):
        Regressor.parse(["S(chi1)", "S(chi1)"], block=1)


def test_ekf_step_equals_equations_4_to_6_by_hand():
    settings = EKFSettings(p0=2.0, q=0.1, r=0.5, eta=0.8)
    ekf = EKFTrainer(settings, [1.0, -1.0])
    H, e = [0.5, 2.0], 0.3
    # M = 1/(R + H'PH) = 1/(0.5 + 2*(0.25 + 4)) = 1/9; K = P H M = [1/9, 4/9]
    assert ekf.update(H, e)
    assert ekf.weights == pytest.approx([1.0 + 0.8 * (1 / 9) * 0.3, -1.0 + 0.8 * (4 / 9) * 0.3], abs=1e-15)
    # P = P - K H' P + Q = 2I - [[1/9*1, 1/9*4], [4/9*1, 4/9*4]] + 0.1 I
    expected = [[2 - 1 / 9 + 0.1, -4 / 9], [-4 / 9, 2 - 16 / 9 + 0.1]]
    for row, want in zip(ekf.P, expected):
        assert row == pytest.approx(want, abs=1e-15)
    scalar = EKFTrainer(EKFSettings(p0=2.0, q=0.1, r=0.5, eta=1.0), [0.0])
    scalar.update([2.0], 1.0)  # M = 1/(0.5 + 8) ; K = 4/8.5
    assert scalar.weights[0] == pytest.approx(4 / 8.5, abs=1e-15)
    assert scalar.P[0][0] == pytest.approx(2 - (4 / 8.5) * 4 + 0.1, abs=1e-15)


@pytest.mark.parametrize("n", [1, 2, 4])
def test_ekf_recovers_known_weights_and_keeps_p_positive_definite(n):
    import numpy as np

    rng = random.Random(n)
    true_w = [rng.uniform(-2, 2) for _ in range(n)]
    ekf = EKFTrainer(EKFSettings(p0=100.0, q=1e-9, r=1e-4), [0.0] * n)
    for _ in range(3000):
        H = [rng.uniform(-1, 1) for _ in range(n)]
        y = sum(w * h for w, h in zip(true_w, H)) + rng.gauss(0.0, 1e-3)
        prediction = sum(w * h for w, h in zip(ekf.weights, H))
        ekf.update(H, y - prediction)
        P = np.array(ekf.P)
        assert np.array_equal(P, P.T)
        assert np.linalg.eigvalsh(P).min() > 0.0
    assert ekf.weights == pytest.approx(true_w, abs=5e-3)


@pytest.mark.parametrize("bad", [(math.nan, [1.0]), (1.0, [math.inf]), (math.inf, [0.5])])
def test_ekf_never_lets_a_non_finite_sample_reach_the_weights(bad):
    e, H = bad
    ekf = EKFTrainer(EKFSettings(p0=1.0, q=0.01, r=0.1), [0.7])
    before_w, before_P = list(ekf.weights), [list(r) for r in ekf.P]
    assert not ekf.update(H, e)
    assert ekf.weights == before_w and ekf.P == before_P and ekf.rejected == 1


def _identifier(**overrides) -> RHONNIdentifier:
    settings = dict(w1_prime=T, w2_prime=0.001, ekf1=EKFSettings(1.0, 0.01, 0.1),
                    ekf2=EKFSettings(1.0, 0.01, 0.1), activation="logistic", beta=1.0)
    settings.update(overrides)
    return RHONNIdentifier(IdentifierSettings(**settings))


def test_identifier_prediction_is_equation_18_by_hand():
    ident = _identifier(w1_initial=(0.4,), w2_initial=(0.2, -0.3))
    ident.reset(0.1, 0.0)
    chi1, chi2, u = 0.2, -0.5, 3.0
    S = lambda x: 1 / (1 + math.exp(-x))
    x1, x2 = ident.predict(chi1, chi2, u)
    assert x1 == pytest.approx(0.4 * S(chi1) + T * chi2, abs=1e-15)
    assert x2 == pytest.approx(0.2 * S(chi1) - 0.3 * S(chi2) + 0.001 * u, abs=1e-15)
    # train: e(k) = chi(k) - x(k) (5), H = the regressor that produced x(k) (6)
    e1, e2 = ident.train(0.25, -0.4)
    assert (e1, e2) == pytest.approx((0.25 - x1, -0.4 - x2), abs=1e-15)
    M = 1 / (0.1 + S(chi1) ** 2)
    assert ident.w1[0] == pytest.approx(0.4 + S(chi1) * M * e1, abs=1e-15)


def test_identifier_starts_at_the_plant_state_and_rejects_zero_controllability_weight():
    ident = _identifier()
    ident.reset(0.3, -0.2)
    assert (ident.x1, ident.x2) == (0.3, -0.2)
    assert ident.train(0.3, -0.2) == (0.0, 0.0)
    with pytest.raises(ValueError, match="w2_prime"):
        _identifier(w2_prime=0.0)


def test_block_control_by_hand_with_the_w1_prime_reading_of_21():
    ident = _identifier(activation="tanh", w1_initial=(0.9,), w2_initial=(0.1, 0.2))
    ident.reset(0.0, 0.0)
    ident.x1, ident.x2 = 0.11, 0.9  # predictions for sample k
    gains = BlockGains(k1=0.3, k2=0.2, tau_max=1e5)
    chi1, chi2, xd = 0.1, 1.0, (0.12, 0.125, 0.13)
    out = block_control(ident, gains, chi1, chi2, *xd)
    S = math.tanh
    z1 = 0.11 - 0.12                                                   # (19)
    x2d = (-0.9 * S(chi1) + 0.125 + 0.3 * z1) / T                      # (21) with 1/w1'
    x1n = 0.9 * S(chi1) + T * chi2
    x2d_next = (-0.9 * S(x1n) + 0.13 + 0.3 * (x1n - 0.125)) / T        # causal x2d(k+1)
    z2 = 0.9 - x2d                                                     # (22)
    ueq = (-(0.1 * S(chi1) + 0.2 * S(chi2)) + x2d_next + 0.2 * z2) / 0.001  # (23)
    assert (out.z1, out.x2d, out.z2, out.u_eq) == pytest.approx((z1, x2d, z2, ueq), rel=1e-12)
    assert out.u == pytest.approx(ueq) and not out.saturated


def test_bound_24_keeps_the_direction_of_u_eq():
    ident = _identifier(w1_initial=(0.0,), w2_initial=(0.0, 0.0))
    ident.reset(0.0, 0.0)
    out = block_control(ident, BlockGains(0.0, 0.0, tau_max=5.0), 0.0, 0.0, 0.0, 0.1, 0.2)
    assert out.saturated and out.u == 5.0 and out.u_eq > 5.0
    out = block_control(ident, BlockGains(0.0, 0.0, tau_max=5.0), 0.0, 0.0, 0.0, -0.1, -0.2)
    assert out.saturated and out.u == -5.0
    with pytest.raises(ValueError, match=r"\|k1\| < 1"):
        BlockGains(1.0, 0.0, 1.0)


@pytest.mark.parametrize("k1,k2", [(0.3, 0.0), (0.5, 0.6), (-0.2, 0.4)])
def test_with_an_identifier_that_equals_the_plant_the_block_dynamics_are_imposed(k1, k2):
    """Plant = the RHONN itself with fixed weights: e = 0, the EKF does not move, and
    (13) holds: z1(k+1) = k1 z1(k) + w1' z2(k), z2(k+1) = k2 z2(k); with k2 = 0 the sliding
    manifold is reached in one step and then z1(k+1) = k1 z1(k)."""
    w1, w2, w1p, w2p = (0.8,), (0.3, 0.5), T, 0.01
    S = math.tanh
    ident = _identifier(activation="tanh", w1_initial=w1, w2_initial=w2, w2_prime=w2p)
    chi1, chi2 = 0.05, 0.0
    ident.reset(chi1, chi2)
    gains = BlockGains(k1, k2, tau_max=1e9)
    xd = lambda k: 0.3 * math.sin(0.01 * k) + 0.1
    zs = []
    for k in range(200):
        e1, e2 = ident.train(chi1, chi2)
        assert abs(e1) < 1e-12 and abs(e2) < 1e-9
        out = block_control(ident, gains, chi1, chi2, xd(k), xd(k + 1), xd(k + 2))
        zs.append((out.z1, out.z2))
        ident.predict(chi1, chi2, out.u)
        chi1, chi2 = (w1[0] * S(chi1) + w1p * chi2,
                      w2[0] * S(chi1) + w2[1] * S(chi2) + w2p * out.u)
    assert ident.w1 == pytest.approx(list(w1), abs=1e-12)
    for (z1, z2), (z1n, z2n) in zip(zs, zs[1:]):
        assert z1n == pytest.approx(k1 * z1 + w1p * z2, abs=1e-10)
        assert z2n == pytest.approx(k2 * z2, abs=1e-8)
    if k2 == 0.0:
        for (z1, _), (z1n, _) in zip(zs[1:], zs[2:]):
            assert z1n == pytest.approx(k1 * z1, abs=1e-10)


def test_the_identifier_is_fed_the_torque_really_applied():
    """Series-parallel: when the drive applied another torque than u(k-1) (a late command
    held, a watchdog stop), x2(k) is re-based on it; NaN (unknown) or the same torque change
    nothing, so a lockstep run is unaffected."""
    ident = _identifier(w2_initial=(0.2, -0.3))
    ident.reset(0.0, 0.0)
    ident.predict(0.1, 0.2, u=4.0)
    x2 = ident.x2
    ident.correct_input(math.nan)
    ident.correct_input(4.0)
    assert ident.x2 == x2
    ident.correct_input(1.5)  # the drive held the previous command, 1.5 N m
    assert ident.x2 == pytest.approx(x2 + 0.001 * (1.5 - 4.0), abs=1e-15)
    ident.correct_input(1.5)
    assert ident.x2 == pytest.approx(x2 + 0.001 * (1.5 - 4.0), abs=1e-15)
