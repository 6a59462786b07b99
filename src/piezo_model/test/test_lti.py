"""Tests of lti_model: ZOH discretisation, split, perturbation, file loading."""

import control
import numpy as np
import pytest
import scipy.signal
import yaml
from piezo_model.lti import load_model, shipped_models

FS_HZ = 63000.0
TABLES = ["table1_voltage", "table2_charge"]
F_CHECK_HZ = np.array([1.0, 10.0, 75.0, 200.0, 213.0, 400.0, 1000.0, 3000.0, 10000.0, 30000.0])


def _control_zoh(model, fs):
    """control.sample_system on a well-conditioned realisation: a cascade of second-order
    sections in time units of 1e-4 s (the expanded sixth-order polynomial spans 1e0..1e23)."""
    scale = 1e4
    sos = scipy.signal.zpk2sos(model.zeros / scale, model.poles / scale,
                               model.gain * scale ** (len(model.zeros) - len(model.poles)), analog=True)
    sys = None
    for row in sos:
        sec = control.ss(control.tf(row[:3], row[3:]))
        sys = sec if sys is None else control.series(sys, sec)
    sys = control.ss(sys.A * scale, sys.B * scale, sys.C, sys.D)
    return control.sample_system(sys, 1.0 / fs, "zoh")


@pytest.mark.parametrize("name", TABLES)
def test_zoh_matches_control_sample_system(name):
    model = load_model(name)
    ref = _control_zoh(model, FS_HZ)(np.exp(2j * np.pi * F_CHECK_HZ / FS_HZ))
    ours = model.zoh_frequency_response(F_CHECK_HZ, FS_HZ)
    _, sos_h = scipy.signal.sosfreqz(model.sos(FS_HZ), worN=2 * np.pi * F_CHECK_HZ / FS_HZ)
    assert np.max(np.abs(ours / ref - 1)) < 1e-6
    assert np.max(np.abs(sos_h / ref - 1)) < 1e-6
    # The expanded transfer function is ill conditioned (~1e-6 relative), still agrees loosely.
    tf_route = control.sample_system(model.transfer_function(), 1.0 / FS_HZ, "zoh")
    assert np.max(np.abs(tf_route(np.exp(2j * np.pi * F_CHECK_HZ / FS_HZ)) / ref - 1)) < 1e-5


@pytest.mark.parametrize("name", TABLES)
def test_zoh_sos_step_response_sample_for_sample(name):
    model = load_model(name)
    n = 3000
    u = np.ones(n)
    y_sos = scipy.signal.sosfilt(model.sos(FS_HZ), u)
    y_ctl = control.forced_response(_control_zoh(model, FS_HZ), T=np.arange(n) / FS_HZ, U=u).outputs
    assert y_sos[0] == 0.0  # strictly proper: one sample of delay, kept by the delay sections
    assert np.max(np.abs(y_sos - y_ctl)) <= 1e-6 * np.max(np.abs(y_ctl))


@pytest.mark.parametrize("name", TABLES)
def test_continuous_response_and_dc_gain(name):
    model = load_model(name)
    g_ctl = model.transfer_function()(2j * np.pi * F_CHECK_HZ[:4])
    assert np.allclose(model.frequency_response(F_CHECK_HZ[:4]), g_ctl, rtol=1e-6)
    assert model.dc_gain() == pytest.approx(float(np.real(model.frequency_response(0.0)[0])), rel=1e-12)
    # ZOH preserves the DC gain.
    assert model.zoh_frequency_response(0.0, FS_HZ)[0].real == pytest.approx(model.dc_gain(), rel=1e-9)


@pytest.mark.parametrize("name", TABLES)
def test_split_product_equals_whole(name):
    model = load_model(name)
    amp, tube = model.split()
    f = np.logspace(0, 4.5, 40)
    assert np.allclose(amp.frequency_response(f) * tube.frequency_response(f), model.frequency_response(f),
                       rtol=1e-12)
    assert amp.dc_gain() == pytest.approx(model.amplifier_gain, rel=1e-12)
    assert len(amp.zeros) == 0 and len(tube.zeros) == len(model.zeros)
    assert len(amp.poles) + len(tube.poles) == len(model.poles)


@pytest.mark.parametrize("name", TABLES)
@pytest.mark.parametrize("shift", [-0.05, 0.02, 0.1])
def test_perturbed_moves_resonance_by_the_factor(name, shift):
    model = load_model(name)
    pert = model.perturbed(resonance_shift=shift)
    light = np.abs(model.poles.real) / np.abs(model.poles) < 0.2
    assert np.allclose(np.sort(np.abs(pert.poles[light])), np.sort(np.abs(model.poles[light])) * (1 + shift),
                       rtol=1e-12)
    assert np.allclose(pert.poles[~light], model.poles[~light])       # amplifier poles untouched
    assert pert.dc_gain() == pytest.approx(model.dc_gain(), rel=1e-12)
    # The first resonance peak of |G| moves by the factor.
    f = np.linspace(150, 280, 26001)
    peak0 = f[np.argmax(np.abs(model.frequency_response(f)))]
    f1 = f * (1 + shift)
    peak1 = f1[np.argmax(np.abs(pert.frequency_response(f1)))]
    assert peak1 == pytest.approx(peak0 * (1 + shift), rel=1e-4)
    assert model.perturbed(gain_error=-0.03).dc_gain() == pytest.approx(0.97 * model.dc_gain(), rel=1e-12)


def test_first_resonance_near_210_hz():
    g = load_model("table1_voltage")
    f = np.linspace(150, 280, 13001)
    assert 205 < f[np.argmax(np.abs(g.frequency_response(f)))] < 220   # paper: "in this case 210Hz"


def test_load_errors_and_roundtrip(tmp_path):
    assert set(TABLES) <= set(shipped_models())
    with pytest.raises(FileNotFoundError, match="shipped models"):
        load_model("no_such_model")
    data = load_model("table1_voltage").to_dict()
    cases = {
        "missing": {k: v for k, v in data.items() if k != "gain"},
        "unstable": {**data, "poles_rad_s": data["poles_rad_s"][:2] + [[9666.62, 0.0]] + data["poles_rad_s"][3:]},
        "unpaired": {**data, "zeros_rad_s": [[-1.0, 2.0]]},
        "drive": {**data, "drive": "current"},
    }
    messages = {"missing": "missing key", "unstable": "stable", "unpaired": "conjugate", "drive": "drive"}
    for key, content in cases.items():
        path = tmp_path / f"{key}.yaml"
        path.write_text(yaml.safe_dump(content))
        with pytest.raises(ValueError, match=messages[key]):
            load_model(str(path))
    bad = tmp_path / "list.yaml"
    bad.write_text("- 1\n- 2\n")
    with pytest.raises(ValueError, match="mapping"):
        load_model(str(bad))
    path = tmp_path / "copy.yaml"
    load_model("table2_charge").save(path)
    again = load_model(str(path))
    assert np.allclose(again.frequency_response(F_CHECK_HZ), load_model("table2_charge").frequency_response(F_CHECK_HZ))
