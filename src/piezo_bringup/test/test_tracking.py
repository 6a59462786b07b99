"""Numerical tests of the tracking monitor (pure Python)."""

import math

import numpy as np
import pytest
from piezo_bringup.aligner import TrackingAligner
from piezo_bringup.tracking import hysteresis_width, tracking_stats, tracking_windows

P = 1000  # samples per period
A = 2.0  # um amplitude: +/-2 um = 4 um range


def sine(n_periods, phase=0.0, amp=A, period=P):
    n = np.arange(n_periods * period)
    return amp * np.sin(2 * np.pi * n / period - phase)


def triangle(n_periods, amp=A, period=P):
    """Triangle starting at -amp, rising for the first half period; also returns slope sign."""
    n = np.arange(n_periods * period)
    ph = (n % period) / period
    d = np.where(ph < 0.5, -amp + 4 * amp * ph, 3 * amp - 4 * amp * ph)
    slope = np.where(ph < 0.5, 1.0, -1.0)
    return d, slope


def test_rms_of_known_sine_error_in_percent_of_range():
    a = 0.1
    d = sine(5)
    m = d + a * np.sin(2 * np.pi * 3 * np.arange(len(d)) / P)  # whole periods of the error too
    st = tracking_stats(d, m, P, 4.0)
    assert st.samples_compared == 5 * P and st.samples_missing == 0 and st.periods == 5
    assert st.rms_error_um == pytest.approx(a / math.sqrt(2), abs=1e-9)
    assert st.rms_error_percent == pytest.approx(a / math.sqrt(2) / 4.0 * 100, abs=1e-6)
    assert st.max_error_um == pytest.approx(a, abs=1e-6)
    assert st.max_error_percent == pytest.approx(2.5, abs=1e-4)


@pytest.mark.parametrize("phi", [0.05, 0.3, 1.0])
def test_hysteresis_width_of_phase_lag_is_2A_sin_phi(phi):
    d, m = sine(4), sine(4, phase=phi)
    st = tracking_stats(d, m, P, 4.0)
    assert st.hysteresis_signed_um == pytest.approx(2 * A * math.sin(phi), abs=1e-9)  # lag -> positive
    assert st.hysteresis_width_percent == pytest.approx(2 * A * math.sin(phi) / 4.0 * 100, abs=1e-7)
    assert st.rising_crossings == 4 and st.falling_crossings == 4
    assert hysteresis_width(d, m, P) == pytest.approx(2 * A * math.sin(phi), abs=1e-9)


def test_hysteresis_width_of_branch_offset_triangle():
    dd = 0.07
    d, slope = triangle(6)
    m = d + dd * slope  # leads on each branch: falling - rising = -2 dd
    st = tracking_stats(d, m, P, 4.0)
    assert st.hysteresis_signed_um == pytest.approx(-2 * dd, abs=1e-12)
    assert st.hysteresis_width_um == pytest.approx(2 * dd, abs=1e-12)
    assert st.rms_error_um == pytest.approx(dd, abs=1e-12)
    # Non-zero mid-range level: same width at offset 0.5 um.
    assert hysteresis_width(d + 0.5, m + 0.5, P, offset_um=0.5) == pytest.approx(2 * dd, abs=1e-12)


def test_perfect_tracking_is_zero():
    d = sine(3)
    st = tracking_stats(d, d.copy(), P)
    assert st.rms_error_um == 0.0 and st.hysteresis_width_um == pytest.approx(0.0, abs=1e-12)


def test_gaps_are_counted_exactly_and_never_bridged():
    d, m = sine(3), sine(3, phase=0.2)
    m_gap, d_gap = m.copy(), d.copy()
    m_gap[100:350] = np.nan  # a lost measured block
    d_gap[1200:1210] = np.nan  # a lost desired block
    d_gap[1205:1300] = np.nan  # overlapping: union counted once
    wins = tracking_windows(d_gap, m_gap, P, 4.0)
    assert [w.first_sample for w in wins] == [0, P, 2 * P]
    assert [w.samples_missing for w in wins] == [250, 100, 0]
    assert [w.samples_compared for w in wins] == [750, 900, 1000]
    # Stats are over the present samples only (no interpolation across the gap).
    keep = np.ones(P, bool)
    keep[100:350] = False
    e = (m - d)[:P][keep]
    assert wins[0].rms_error_um == pytest.approx(np.sqrt(np.mean(e * e)), rel=1e-12)
    # The falling crossing at n=500 is still present -> width unaffected in window 0.
    assert wins[0].hysteresis_width_um == pytest.approx(2 * A * math.sin(0.2), abs=1e-9)
    # A gap straddling the rising crossing removes it -> NaN width rather than a guess.
    m2 = m.copy()
    m2[995:1010] = np.nan
    w2 = tracking_windows(d, m2, P, 4.0)
    assert w2[1].rising_crossings == 0 and math.isnan(w2[1].hysteresis_width_um)


def test_phase_origin_and_discard_align_windows_to_whole_periods():
    origin, first = 250, 100
    n = np.arange(first, first + 6 * P)
    d = A * np.sin(2 * np.pi * (n - origin) / P)
    m = A * np.sin(2 * np.pi * (n - origin) / P - 0.4)
    wins = tracking_windows(d, m, P, 4.0, first_sample=first, phase_origin_sample=origin, discard_samples=1)
    # discard 1 sample -> rounded up to one whole period.
    assert wins[0].first_sample == origin + P
    assert all((w.first_sample - origin) % P == 0 for w in wins)
    assert wins[-1].samples_missing == origin - first  # trailing partial window: span ends 150 before it
    full = [w for w in wins if w.samples_missing == 0]
    assert len(full) == 4
    for w in full:
        assert w.hysteresis_width_um == pytest.approx(2 * A * math.sin(0.4), abs=1e-9)
    st = tracking_stats(d, m, P, first_sample=first, phase_origin_sample=origin, discard_samples=1)
    assert st.first_sample == origin + P and st.periods == 4 and st.samples_missing == 0


def same(got, ref):
    """Every field bit-identical (NaN equals NaN)."""
    assert len(got) == len(ref)
    np.testing.assert_equal([w.as_dict() for w in got], [w.as_dict() for w in ref])


def blocks(first, x, sizes, rng):
    out, i = [], 0
    while i < len(x):
        k = int(rng.choice(sizes))
        out.append((first + i, x[i : i + k]))
        i += k
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_streaming_aligner_equals_array_function(seed):
    rng = np.random.default_rng(seed)
    first, origin = 37, 12
    n_total = 7 * P + 321
    n = np.arange(first, first + n_total)
    d = A * np.sin(2 * np.pi * (n - origin) / P)
    m = A * np.sin(2 * np.pi * (n - origin) / P - 0.3) + 0.01 * rng.standard_normal(n_total)
    d[2000:2100] = np.nan
    db = blocks(first, d, [64, 100, 257], rng)
    mb = blocks(first, m, [50, 128], rng)
    del mb[10]  # a measured block absent altogether
    lost = mb[10 - 1][0] + len(mb[10 - 1][1]), mb[10][0]
    m_ref = m.copy()
    m_ref[lost[0] - first : lost[1] - first] = np.nan
    # Interleave and locally shuffle arrival order (reordering within the lag tolerance).
    tagged = [("d", b) for b in db] + [("m", b) for b in mb]
    tagged.sort(key=lambda t: t[1][0] + rng.uniform(-300, 300))
    al = TrackingAligner(P, window_periods=2, phase_origin_sample=origin, discard_samples=P // 2, max_lag_samples=800)
    got = []
    for kind, (f, x) in tagged:
        got += (al.add_desired if kind == "d" else al.add_measured)(f, x)
    got += al.flush()
    ref = tracking_windows(
        d, m_ref, P, window_periods=2, first_sample=first, phase_origin_sample=origin, discard_samples=P // 2
    )
    assert al.late_samples == 0
    same(got, ref)
    grid = origin + P  # discard P/2 rounds up to one whole period
    assert got[0].first_sample == grid
    assert sum(w.samples_missing for w in got[:-1]) == 100 + len(range(max(lost[0], grid), lost[1]))


def test_aligner_emits_in_order_with_bounded_memory_and_reports_dead_stream():
    d = sine(30)
    al = TrackingAligner(P, max_pending_windows=4)
    out = []
    for i in range(0, len(d), 100):
        out += al.add_desired(i, d[i : i + 100])  # measured never arrives
        assert len(al._pending) <= 5
    assert [w.first_sample for w in out] == [k * P for k in range(len(out))]
    assert len(out) >= 25 and all(w.samples_missing == P and w.samples_compared == 0 for w in out)
    # Late measured data for emitted windows is dropped and counted, not silently merged.
    al.add_measured(0, d[:100])
    assert al.late_samples == 100


def test_aligner_window_completes_immediately_when_both_streams_cover_it():
    d = sine(2)
    al = TrackingAligner(P)
    assert al.add_measured(0, d[:P]) == []
    (w,) = al.add_desired(0, d[:P])
    assert w.first_sample == 0 and w.samples_compared == P


def test_aperiodic_windows():
    rng = np.random.default_rng(5)
    d = rng.uniform(-2, 2, 1000)
    m = d + 0.2
    wins = tracking_windows(d, m, None, 4.0, window_samples=300)
    assert [w.first_sample for w in wins] == [0, 300, 600, 900]
    assert wins[-1].samples_missing == 200 and wins[0].periods == 0
    assert wins[0].rms_error_percent == pytest.approx(5.0, abs=1e-9)
    al = TrackingAligner(None, window_samples=300)
    got = al.add_desired(0, d) + al.add_measured(0, m) + al.flush()
    same(got, wins)


def test_neighbourhood_fit_keeps_sensor_noise_out_of_the_width():
    # 10 Hz-like triangle sampled densely, a known 0.06 um branch offset, 0.03 um noise.
    p = 6300
    t = np.arange(20 * p)
    d = 2.0 * (2 / np.pi) * np.arcsin(np.sin(2 * np.pi * t / p))
    slope = np.sign(np.gradient(d))
    rng = np.random.default_rng(0)
    m = d - 0.03 * slope + rng.normal(0, 0.03, len(d))
    plain = tracking_stats(d, m, p, 4.0).hysteresis_width_um
    fitted = tracking_stats(d, m, p, 4.0, fit_half_width=64).hysteresis_width_um
    # Expected 0.06 um; two-sample interpolation is off by the noise of 40 crossings.
    assert abs(fitted - 0.06) < 0.003
    assert abs(fitted - 0.06) < abs(plain - 0.06)
