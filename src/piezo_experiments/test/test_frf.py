"""Tests of the pure FRF estimation (piezo_bringup.frf): synthetic data through a known ZOH model."""

import numpy as np
import pytest
import scipy.signal
from piezo_model.lti import load_model

from piezo_experiments import frf

FS = 63000.0
P = 31500  # 0.5 s period, 2 Hz grid


@pytest.fixture(scope="module")
def voltage_model():
    return load_model("table1_voltage")


def _excite_and_filter(model, n_periods=5, noise=0.0, seed=3, scale=6.0, lines=60):
    bins = frf.log_spaced_bins(10.0, 5000.0, lines, P, FS)
    # Lines raised where the plant is small, as the frf command does.
    weight = np.clip(np.sqrt(model.dc_gain() / np.abs(model.zoh_frequency_response(bins * FS / P, FS))), 0.25, 4)
    u1 = scale * frf.multisine_table(P, bins, weight, seed=1, tries=2, iterations=30)
    u = np.tile(u1, n_periods + 1)
    y = scipy.signal.sosfilt(model.sos(FS), u)
    y = y + noise * np.random.default_rng(seed).standard_normal(len(y))
    return bins, u[P:], y[P:]  # one period discarded: the transient has decayed


def test_log_spaced_bins_are_unique_sorted_and_in_band():
    bins = frf.log_spaced_bins(10.0, 5000.0, 100, P, FS)
    f = bins * FS / P
    assert np.all(np.diff(bins) > 0)
    assert f[0] == pytest.approx(10.0) and f[-1] == pytest.approx(5000.0)
    assert 80 <= len(bins) <= 100  # low end merges bins on the 2 Hz grid
    with pytest.raises(ValueError):
        frf.log_spaced_bins(10.0, 40000.0, 10, P, FS)


def test_multisine_table_has_lines_only_at_bins_and_peak_one():
    bins = frf.log_spaced_bins(10.0, 5000.0, 50, P, FS)
    x = frf.multisine_table(P, bins, np.linspace(1, 2, len(bins)), seed=0, tries=2, iterations=20)
    assert np.max(np.abs(x)) == pytest.approx(1.0)
    spec = np.abs(np.fft.rfft(x))
    others = np.delete(spec, bins)
    assert np.max(others) < 1e-9 * np.max(spec)
    a = spec[bins]
    assert np.allclose(a / a[0], np.linspace(1, 2, len(bins)), rtol=1e-9)
    assert frf.crest_factor(x) < frf.crest_factor(frf.multisine_table(P, bins, np.linspace(1, 2, len(bins)), seed=0,
                                                                      tries=1, iterations=0))


def test_noise_free_recovery_is_exact(voltage_model):
    bins, u, y = _excite_and_filter(voltage_model, n_periods=3)
    est = frf.periodic_frf(u, y, P, bins, FS)
    ref = voltage_model.zoh_frequency_response(est.f_hz, FS)
    c = frf.compare(est.f_hz, est.h, ref)
    assert c["max_mag_error_db"] < 1e-6 and c["max_phase_error_deg"] < 1e-5
    assert np.all(est.coherence > 1 - 1e-9)
    assert est.n_periods == 3


def test_noisy_recovery_within_0p1_db_and_1_deg(voltage_model):
    # The frf command's noise (0.02 um rms) and level; 16 periods for a 0.1 dB worst line.
    bins, u, y = _excite_and_filter(voltage_model, n_periods=16, noise=0.02)
    est = frf.periodic_frf(u, y, P, bins, FS)
    ref = voltage_model.zoh_frequency_response(est.f_hz, FS)
    c = frf.compare(est.f_hz, est.h, ref, 10.0, 5000.0)
    assert c["max_mag_error_db"] < 0.1
    assert c["max_phase_error_deg"] < 1.0
    assert np.min(est.coherence) > 0.99
    # The standard error predicts the scatter: errors are within a few standard errors.
    z = np.abs(est.h - ref) / np.abs(est.h_std)
    assert np.median(z) < 3


def test_coherence_drops_when_output_is_mostly_noise(voltage_model):
    bins, u, y = _excite_and_filter(voltage_model, n_periods=8, noise=5.0)
    est = frf.periodic_frf(u, y, P, bins, FS)
    assert np.min(est.coherence) < 0.9


def test_wrong_model_gives_a_large_error(voltage_model):
    bins, u, y = _excite_and_filter(voltage_model, n_periods=4, noise=0.02)
    est = frf.periodic_frf(u, y, P, bins, FS)
    wrong = voltage_model.perturbed(resonance_shift=0.05)
    c = frf.compare(est.f_hz, est.h, wrong.zoh_frequency_response(est.f_hz, FS), 10.0, 5000.0)
    assert c["max_mag_error_db"] > 3 or c["max_phase_error_deg"] > 20
    up_to = frf.passing_band(est.f_hz, est.h, wrong.zoh_frequency_response(est.f_hz, FS), 1.0, 5.0)
    assert up_to is not None and up_to < 300.0
    charge = load_model("table2_charge")
    c2 = frf.compare(est.f_hz, est.h, charge.zoh_frequency_response(est.f_hz, FS))
    assert c2["max_mag_error_db"] > 3  # DC gain 0.30 vs 0.62 um/V


def test_pure_delay_shows_as_phase_error(voltage_model):
    bins, u, y = _excite_and_filter(voltage_model, n_periods=2)
    y_late = np.roll(y, 1)  # one sample later (periodic data, so a roll is exact)
    est = frf.periodic_frf(u, y_late, P, bins, FS)
    c = frf.compare(est.f_hz, est.h, voltage_model.zoh_frequency_response(est.f_hz, FS))
    assert c["max_phase_error_deg"] == pytest.approx(360 * 5000 / FS, rel=1e-6)
    assert c["worst_phase_f_hz"] == pytest.approx(5000.0)
    assert c["max_mag_error_db"] < 1e-6


def test_welch_h1_agrees_with_periodic_estimate(voltage_model):
    bins, u, y = _excite_and_filter(voltage_model, n_periods=8, noise=0.02)
    f = bins * FS / P
    sel = (f > 50) & (f < 3000)
    fw, hw, coh = frf.welch_h1(u, y, FS, nperseg=P, f_hz=f[sel])
    ref = voltage_model.zoh_frequency_response(fw, FS)
    c = frf.compare(fw, hw, ref)
    assert c["max_mag_error_db"] < 1.0 and c["max_phase_error_deg"] < 5.0
    assert np.median(coh) > 0.9


def test_wrap_and_input_checks():
    assert frf.wrap_deg(190.0) == pytest.approx(-170.0)
    assert frf.wrap_deg(-180.0) == pytest.approx(180.0)
    with pytest.raises(ValueError):
        frf.periodic_frf(np.zeros(P), np.zeros(P), P, [10], FS)  # one period only
    u = np.ones(3 * P)
    y = u.copy()
    y[5] = np.nan
    with pytest.raises(ValueError):
        frf.periodic_frf(u, y, P, [10], FS)
