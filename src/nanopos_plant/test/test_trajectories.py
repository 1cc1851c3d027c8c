"""Trajectories: modified triangle (§2.11), filtered PRBS (§2.4.1), steps, raster, sinusoid."""
from __future__ import annotations

import math

import numpy as np
import pytest

from nanopos_plant.models.trajectories import (
    BandLimitedNoise,
    FilteredPRBS,
    FilteredSteps,
    ModifiedTriangle,
    RasterScan,
    Sinusoid,
    prbs_bits,
)

UM = 1e-6


@pytest.mark.parametrize("nd", [1, 2, 3, 4])
def test_triangle_derivatives_below_n_d_are_continuous(nd: int) -> None:
    tr = ModifiedTriangle(5 * UM, 5.0, 50e3, linear_fraction=0.9, derivatives=nd)
    eps = 1e-10
    for t in (tr.t1, tr.t2, tr.period / 2 + tr.t1, tr.period / 2 + tr.t2):
        lo = tr.evaluate(np.array([t - eps]))
        hi = tr.evaluate(np.array([t + eps]))
        scale = (tr.amplitude, tr.slope, tr.slope / (tr.t2 - tr.t1))
        jumps = [abs(float(hi[j][0] - lo[j][0])) / scale[j] for j in range(3)]
        # derivatives 0 .. nd-1 are continuous: jumps of order eps only (1e-10 s of a 0.2 s period)
        for j in range(min(nd, 3)):
            assert jumps[j] < 1e-6, (nd, t, j, jumps)
        if nd <= 2:
            assert jumps[nd] > 0.1  # the n_d-th derivative jumps (only it, §2.11)


def test_triangle_linear_fraction_and_slope() -> None:
    tr = ModifiedTriangle(5 * UM, 5.0, 50e3, linear_fraction=0.9, derivatives=2)
    r, v, a = tr.frame(0, 10000)  # one period
    linear = np.abs(r) < tr.linear_amplitude * (1 - 1e-9)
    curved = np.abs(r) > tr.linear_amplitude * (1 + 1e-9)
    # exactly linear inside ±h alpha: slope ±4 alpha / tau_p, no acceleration
    np.testing.assert_allclose(np.abs(v[linear]), 4 * 5 * UM * 5.0, rtol=1e-12)
    assert np.all(a[linear] == 0)
    # outside the linear range the polynomial is curved
    assert np.all(np.abs(a[curved]) > 0)
    assert tr.linear_amplitude == pytest.approx(4.5 * UM)  # fig. 2.5: 5.0 µm amplitude, 4.5 µm linear range
    # the linear share of the period is h
    assert linear.mean() == pytest.approx(0.9, abs=2e-4)


def test_triangle_velocity_is_derivative_of_position() -> None:
    tr = ModifiedTriangle(1 * UM, 80.0, 100e3, linear_fraction=0.8, derivatives=3)
    r, v, a = tr.frame(123, 5000)
    dt = 1 / 100e3
    # central differences err by dt^2 |r'''| / 6: ~1e-4 of the slope inside the polynomial
    np.testing.assert_allclose(np.gradient(r, dt)[1:-1], v[1:-1], atol=1e-3 * tr.slope)
    # at the jumps of r''' the central difference of v errs by O(dt r'''): ~1 % of max |r''|
    np.testing.assert_allclose(np.gradient(v, dt)[1:-1], a[1:-1], atol=2e-2 * np.abs(a).max())


def test_triangle_from_linear_range_and_validation() -> None:
    tr = ModifiedTriangle.from_linear_range(2 * UM, 0.8, 50.0, 40e3)
    assert tr.amplitude == pytest.approx(2.5 * UM)
    with pytest.raises(ValueError, match="linear_fraction"):
        ModifiedTriangle(1e-6, 1.0, 1e3, linear_fraction=1.5)
    with pytest.raises(ValueError, match="derivatives"):
        ModifiedTriangle(1e-6, 1.0, 1e3, derivatives=0)


def test_thesis_prbs_has_38750_samples_40_hz_bits_and_5_um_levels() -> None:
    prbs = FilteredPRBS.thesis_2_4_1()
    assert prbs.length == 38750  # §2.4.1
    assert prbs.samples_per_level * prbs.bit_rate_hz == pytest.approx(50e3)  # 40 Hz bits at 50 kHz
    np.testing.assert_allclose(np.unique(prbs.levels), [-5 * UM, 5 * UM], rtol=1e-12)
    r, v, a = prbs.frame(0, 2 * prbs.length)
    # periodic steady state: the second period repeats the first
    np.testing.assert_allclose(r[: prbs.length], r[prbs.length:], atol=1e-15)
    # 10 Hz 2nd-order Butterworth: at most its 4.3 % overshoot of a 10 µm step beyond ±5 µm
    assert 5 * UM < np.abs(r).max() < 5 * UM + 0.044 * 10 * UM
    dt = 1 / 50e3
    np.testing.assert_allclose(np.gradient(r, dt)[1:-1], v[1:-1], atol=1e-3 * np.abs(v).max())


def test_prbs_bits_are_maximal_length() -> None:
    for n in (5, 7, 10):
        bits = prbs_bits(n)
        assert bits.size == 2**n - 1
        assert int((bits > 0).sum()) == 2 ** (n - 1)  # m-sequence: one more 1 than 0
        # two-valued periodic autocorrelation of an m-sequence
        ac = [int(np.dot(bits, np.roll(bits, s))) for s in range(1, 6)]
        assert ac == [-1] * 5


def test_broadband_prbs_for_identification() -> None:
    prbs = FilteredPRBS.broadband(1.0, 10e3, bandwidth_hz=1e3)
    r, v, _ = prbs.frame(0, prbs.length)
    assert prbs.samples_per_level == 10 and set(np.unique(r)) == {-1.0, 1.0}
    assert np.all(v == 0)


def test_filtered_steps_start_at_rest_and_settle() -> None:
    steps = FilteredSteps([1 * UM, -1 * UM], dwell_s=0.05, sample_rate_hz=10e3, filter_cutoff_hz=100.0)
    r, v, _ = steps.frame(-10, 1500)
    assert np.all(r[:10] == 0)
    assert r[10 + 499] == pytest.approx(1 * UM, rel=1e-6)  # 50 ms = 31 time constants
    assert r[-1] == pytest.approx(-1 * UM, rel=1e-6)  # holds the last level after the sequence
    assert np.abs(v[-1]) < 1e-9


def test_raster_x_triangle_and_y_staircase() -> None:
    rs = RasterScan(5 * UM, 10.0, 8 * UM, 5, 10e3, y_mode="staircase")
    (x, _, _), (y, _, _) = rs.frame(0, rs.frame_samples)
    half = 500  # samples per scan line at 10 Hz line rate
    ends = y[half * np.arange(5) + int(0.95 * half)]
    # 40 Hz smoothing settles to e^{-zeta omega t} ~ 2e-4 of the 8 µm flyback by the line end
    np.testing.assert_allclose(np.diff(ends), 2 * UM, rtol=2e-3)  # pitch = 8 µm / 4
    assert np.abs(x).max() <= 5 * UM
    ramp = RasterScan(5 * UM, 10.0, 8 * UM, 5, 10e3, y_mode="ramp")
    _, (yr, vr, _) = ramp.frame(0, ramp.frame_samples)
    np.testing.assert_allclose(vr, 8 * UM / 0.25)
    assert yr[0] == pytest.approx(-4 * UM)


def test_sinusoid_derivatives() -> None:
    s = Sinusoid(30.0, 178.3, 50e3)
    r, v, a = s.frame(0, 100)
    w = 2 * math.pi * 178.3
    np.testing.assert_allclose(a, -w * w * r, atol=1e-9 * w * w * 30)


def test_band_limited_noise_is_seeded_and_has_the_rms() -> None:
    a = BandLimitedNoise(1.0, 1e3, 10e3, seed=1).frame(0, 40000)[0]
    b = BandLimitedNoise(1.0, 1e3, 10e3, seed=1).frame(0, 40000)[0]
    np.testing.assert_array_equal(a, b)
    # a 4th-order Butterworth passes ~1.03 x the ideal band's power; estimate noise ~1 %
    assert np.std(a) == pytest.approx(1.0, rel=0.05)


def test_sample_matches_frame() -> None:
    tr = ModifiedTriangle(1 * UM, 50.0, 40e3)
    r, v, a = tr.frame(1000, 3)
    s = tr.sample(1001)
    assert (s.position, s.velocity, s.acceleration) == (r[1], v[1], a[1])


def _knot_distance(tr: ModifiedTriangle, t: np.ndarray) -> np.ndarray:
    """Distance (s) of each t from the nearest knot t1, t2 of either half period."""
    th = np.mod(t - tr.delay_s, tr.period / 2)
    return np.min(np.abs(th[:, None] - np.array([0.0, tr.t1, tr.t2, tr.period / 2])[None, :]), axis=1)


@pytest.mark.parametrize(("args", "length"), [
    ((1 * UM, 50.0, 100e3), 2000),  # the bench's triangle: 2000 samples per period
    ((1 * UM, 80.0, 100e3, 0.8, 3), 1250),
    ((1 * UM, 30.0, 100e3, 0.5, 2, 2 * UM, 3.3e-5), 10000),  # 3 periods = 10 000 samples; delay, offset
    ((5 * UM, 5.0, 50e3, 0.9, 1), 10000),
    ((1 * UM, 50.0, 100e3, 1.0), 2000),  # h = 1: a plain triangle
])
def test_triangle_table_gives_the_evaluated_values(args: tuple[float, ...], length: int) -> None:
    tr = ModifiedTriangle(*args)  # type: ignore[arg-type]
    assert tr._table_len == length
    nd = tr.derivatives if tr._poly is not None else 1  # h = 1: rdot jumps at the apex
    # within the table's span the values are evaluate's, bit for bit
    for k0, n in ((0, length), (17, 100), (length - 30, 30)):
        for got, want in zip(tr.frame(k0, n), tr.evaluate(tr.times(k0, n)), strict=True):
            np.testing.assert_array_equal(got, want)
    r_all, v_all, a_all = tr.frame(0, length)
    if tr._poly is not None and tr._poly.degree() >= 3:
        jerk = float(np.max(np.abs(tr._poly.deriv(3)(np.linspace(-(tr.t2 - tr.t1) / 2, (tr.t2 - tr.t1) / 2, 1001)))))
    else:
        jerk = 0.0
    slopes = (float(np.max(np.abs(v_all))), float(np.max(np.abs(a_all))), jerk)
    scales = (float(np.max(np.abs(r_all))), slopes[0], slopes[1])
    # later periods, wrapping frames, frames longer than the table, negative k
    for k0, n in ((length - 40, 100), (123_456, 3000), (10**7 + 17, 2 * length + 5), (-555, 300)):
        table_frame = tr.frame(k0, n)
        times = tr.times(k0, n)
        direct = tr.evaluate(times)
        far = _knot_distance(tr, times) > 1e-9 * tr.period
        for j in range(3):
            # evaluate rounds t_k mod tau_p to ~eps * t_k (the table indexes k mod its length
            # exactly): values differ by that time error times the next derivative, plus rounding
            tol = 16 * np.finfo(float).eps * ((abs(times).max() + tr.period) * slopes[j] + scales[j])
            sel = far if j >= nd else np.ones(n, bool)  # the n_d-th derivative jumps at a knot
            assert np.max(np.abs(table_frame[j] - direct[j])[sel], initial=0.0) <= tol, (k0, j)
    # frames are fresh arrays: writing one changes neither the table nor the next frame
    r, _, _ = tr.frame(5, 10)
    r[:] = 1.0
    np.testing.assert_array_equal(tr.frame(5, 10)[0], tr.evaluate(tr.times(5, 10))[0])


def test_triangle_without_a_whole_sample_period_evaluates_directly() -> None:
    tr = ModifiedTriangle(2 * UM, 37.3, 100e3, 0.7, 4, offset=1 * UM, delay_s=1.3e-4)
    assert tr._table_len == 0  # 100e3 / 37.3 samples: no whole number within 16 periods
    for got, want in zip(tr.frame(98_765, 500), tr.evaluate(tr.times(98_765, 500)), strict=True):
        np.testing.assert_array_equal(got, want)
