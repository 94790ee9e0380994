"""Reference trajectories: the paper's (with the (kT)^3 reading), the others, the preview."""
from __future__ import annotations

import math

import numpy as np
import pytest

from neural_block_control.core.references import (
    ChirpReference,
    ConstantReference,
    PaperReference,
    PreviewWindow,
    SinusoidReference,
    SmoothStepReference,
    TableReference,
    make_reference,
)
from neural_block_control.core.velocity import VelocityEstimator

T = 0.0025
SHOULDER = PaperReference(math.pi / 4, math.pi / 18, -2.0, 5.0)
ELBOW = PaperReference(math.pi / 3, 25 * math.pi / 36, -1.8, 1.0)


def test_paper_reference_starts_at_zero_at_rest():
    for ref in (SHOULDER, ELBOW):
        assert ref.evaluate(0.0) == (0.0, 0.0, 0.0)
        assert ref.preview(0, T)[0] == 0.0


def test_the_cube_applies_to_kT():
    # x_d(k) = b (1 - e^{d (kT)^3}) + c (1 - e^{d (kT)^3}) sin(w kT); at t = 1 s, k = 400
    k = 400
    expected = (1 - math.exp(-2.0)) * (math.pi / 4 + math.pi / 18 * math.sin(5.0))
    assert SHOULDER.preview(k, T)[0] == pytest.approx(expected, abs=1e-15)
    # the literal e^{d k T^3} would leave the arm still: below 1e-4 rad after 20 s
    literal = (1 - math.exp(-2.0 * 8000 * T ** 3)) * (math.pi / 4 + math.pi / 18)
    assert literal < 1e-3 and SHOULDER.position(20.0) > 0.6


def test_preview_is_indexed_by_sample_and_consistent_across_windows():
    window_k = SHOULDER.preview(1000, T, 3)
    window_before = SHOULDER.preview(999, T, 4)
    assert window_k == window_before[1:]  # bit-identical values
    assert window_k[2] == SHOULDER.position(1002 * T)


@pytest.mark.parametrize("n", [3, 5])
def test_preview_window_gives_the_previews_bit_for_bit(n):
    """The in-process loop's sliding window: consecutive samples reuse the points they share,
    any other k (a restart, a skip) is evaluated afresh; every window is preview's."""
    window = PreviewWindow(ELBOW, T, n)
    for k in [*range(0, 40), 7, 8, 100, 102, 103, *range(5000, 5010)]:
        points = window(k)
        assert points == ELBOW.preview(k, T, n) and len(points) == n
        points[-1] = math.nan  # the caller's copy: the next window is not affected


@pytest.mark.parametrize("ref", [
    SHOULDER, ELBOW, ConstantReference(0.4), SmoothStepReference(0.1, 1.2, 0.5, 2.0),
    SinusoidReference(0.2, 0.5, 3.0, 0.1), ChirpReference(0.0, 0.3, 1.0, 8.0, 2.0),
])
def test_velocity_and_acceleration_match_finite_differences(ref):
    h = 1e-5
    for t in (0.3, 0.9, 1.7, 2.6):
        p, v, a = ref.evaluate(t)
        assert p == pytest.approx(ref.position(t), abs=1e-12)
        assert v == pytest.approx((ref.position(t + h) - ref.position(t - h)) / (2 * h), abs=1e-5)
        numeric_a = (ref.position(t + h) - 2 * p + ref.position(t - h)) / h ** 2
        assert a == pytest.approx(numeric_a, abs=2e-3 * max(1.0, abs(a)))


@pytest.mark.parametrize("ref", [SHOULDER, ELBOW, PaperReference(0.3, -0.2, -0.5, 2.0, offset=-1.1),
                                 SinusoidReference(0.1, 0.4, 3.0, 0.2)])
def test_a_whole_runs_samples_at_once_are_the_sample_by_sample_values(ref):
    """evaluate_many (the feasibility check's, numpy for the paper's family) gives evaluate's
    values at every time, to rounding."""
    import numpy as np
    times = np.arange(4800) * T
    many = ref.evaluate_many(times)
    one = np.array([ref.evaluate(float(t)) for t in times])
    assert many.shape == (4800, 3)
    np.testing.assert_allclose(many, one, rtol=1e-12, atol=1e-12)


def test_smooth_step_holds_its_ends():
    ref = SmoothStepReference(0.1, 1.2, 0.5, 2.0)
    assert ref.evaluate(0.2) == (0.1, 0.0, 0.0)
    assert ref.evaluate(3.0) == (1.2, 0.0, 0.0)
    assert ref.position(1.5) == pytest.approx(0.65)


def test_table_reference_from_csv(tmp_path):
    path = tmp_path / "ref.csv"
    path.write_text("time,shoulder,elbow\n0,0,0\n1,0.5,1\n2,0.5,2\n")
    ref = TableReference.from_csv(path, "elbow")
    assert ref.position(0.5) == pytest.approx(0.5)
    assert ref.position(5.0) == 2.0  # held at the end
    assert ref.evaluate(0.5)[1] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="no column 'wrist'"):
        TableReference.from_csv(path, "wrist")
    made = make_reference({"type": "table", "file": str(path), "column": "shoulder"})
    assert made.position(1.0) == 0.5


def test_make_reference_errors_name_what_is_missing():
    with pytest.raises(ValueError, match="needs parameter 'omega'"):
        make_reference({"type": "paper", "b": 1.0, "c": 0.0, "d": -1.0})
    with pytest.raises(ValueError, match="one of"):
        make_reference({"type": "square"})
    with pytest.raises(ValueError, match="d"):
        make_reference({"type": "paper", "b": 1.0, "c": 0.0, "d": 1.0, "omega": 1.0})


def test_velocity_by_backward_difference_of_quantized_position():
    resolution = 2 * math.pi / 1024000
    est = VelocityEstimator("difference", T)
    est.reset(0.0)
    true_v = 0.8
    measured = []
    for k in range(1, 400):
        q = math.floor(true_v * k * T / resolution) * resolution
        measured.append(est(q, math.nan))
    mean = sum(measured) / len(measured)
    assert mean == pytest.approx(true_v, rel=1e-3)
    # each estimate is off by at most one count per period
    assert max(abs(v - true_v) for v in measured) <= resolution / T + 1e-12
    assert VelocityEstimator("measured", T)(0.3, 1.25) == 1.25
    with pytest.raises(ValueError, match="velocity_source"):
        VelocityEstimator("kalman", T)
