"""Rational-model identification (piezo_bringup.identify): recovery from synthetic data, YAML round trip."""

import numpy as np
import pytest
from piezo_experiments.identify import (
    fit_error,
    identify,
    match_roots,
    model_from_fit,
    remove_zoh,
    root_table,
    sk_fit,
    zpk_response,
)
from piezo_model.lti import load_model

from piezo_experiments import frf

FS = 63000.0


def lines(n=120, f_min=10.0, f_max=5000.0):
    return frf.log_spaced_bins(f_min, f_max, n, 31500, FS) * FS / 31500


def nearest_rel(a, b):
    """Largest relative distance from each root of b to the nearest root of a."""
    return max(abs(a[np.argmin(np.abs(a - t))] / t - 1) for t in b)


@pytest.mark.parametrize("name", ["table1_voltage", "table2_charge"])
def test_recovers_a_known_model_from_noiseless_data(name):
    m = load_model(name)
    f = lines()
    fit = identify(f, m.frequency_response(f), 4, 6)
    assert abs(fit.gain / m.gain - 1) < 1e-3
    assert nearest_rel(fit.zeros, m.zeros) < 1e-3
    assert nearest_rel(fit.poles, m.poles) < 1e-3
    assert fit.max_mag_error_db < 1e-3 and fit.max_phase_error_deg < 1e-2


@pytest.mark.parametrize("name", ["table1_voltage", "table2_charge"])
def test_recovers_a_perturbed_model_from_its_sampled_response(name):
    """Sampled (ZOH) data of a truth, the ZOH removed with another reference (the shipped table)."""
    ref = load_model(name)
    truth = ref.perturbed(resonance_shift=0.02, damping_scale=1.5)
    f = lines()
    h_c = remove_zoh(f, truth.zoh_frequency_response(f, FS), ref, FS)
    fit = identify(f, h_c, 4, 6)
    # Second pass with the fit as its own reference: self-consistent.
    h_c2 = remove_zoh(f, truth.zoh_frequency_response(f, FS), model_from_fit(fit, ref, "p1"), FS)
    fit2 = identify(f, h_c2, 4, 6)
    rows = match_roots(fit2.poles, truth.poles) + match_roots(fit2.zeros, truth.zeros)
    assert len(rows) == 3   # 212 Hz and 3 kHz modes, 404 Hz zero pair
    for r in rows:
        assert abs(r["frequency_error"]) < 1e-3 and abs(r["damping_error"]) < 1e-2
    assert nearest_rel(fit2.poles, truth.poles) < 1e-3 and nearest_rel(fit2.zeros, truth.zeros) < 2e-3


def test_noisy_data_weighted_fit_is_close():
    m = load_model("table2_charge")
    f = lines()
    rng = np.random.default_rng(3)
    sigma = 0.003
    h = m.frequency_response(f) * (1 + sigma * (rng.standard_normal(len(f)) + 1j * rng.standard_normal(len(f))))
    fit = identify(f, h, 4, 6, weights=np.full(len(f), 1 / sigma))
    for r in match_roots(fit.poles, m.poles) + match_roots(fit.zeros, m.zeros):
        assert abs(r["frequency_error"]) < 0.005 and abs(r["damping_error"]) < 0.1


def test_sk_gives_stable_poles_and_the_model_yaml_loads(tmp_path):
    m = load_model("table1_voltage")
    f = lines()
    z, p, k = sk_fit(f, m.frequency_response(f), 4, 6)
    assert np.all(p.real < 0)
    fit = identify(f, m.frequency_response(f))
    model = model_from_fit(fit, m, "ident")
    path = tmp_path / "ident.yaml"
    model.save(path)
    back = load_model(str(path))
    assert back.drive == "voltage" and back.amplifier_gain == m.amplifier_gain
    assert len(back.amplifier_poles) == 2 and nearest_rel(back.amplifier_poles, m.amplifier_poles) < 1e-3
    np.testing.assert_allclose(back.frequency_response(f), m.frequency_response(f), rtol=1e-6)
    amp, tube = back.split()   # the amplifier emulation's partition works on it
    np.testing.assert_allclose(amp.frequency_response(f) * tube.frequency_response(f), back.frequency_response(f),
                               rtol=1e-9)
    text = root_table(back, "identified")
    assert "gain k" in text and text.count("\n") == 8
    err = fit_error(f, m.frequency_response(f), zpk_response(back.zeros, back.poles, back.gain, f))
    assert err["max_mag_error_db"] < 1e-3


def test_too_few_lines_refused():
    with pytest.raises(ValueError, match="lines"):
        identify(np.array([10.0, 20.0]), np.array([1.0, 1.0 + 0j]), 4, 6)
