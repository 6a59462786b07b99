"""Tube actuator: exact linear limit, streaming, large-signal gain, validation.

The Fig. 4 calibration itself is in piezo_experiments (``calibrate-hysteresis``).
"""

import numpy as np
import pytest
import scipy.signal
from piezo_model.lti import load_model
from piezo_model.tube import TubeActuator, default_hysteresis_config, load_hysteresis_config

FS = 63000.0
CONFIG = default_hysteresis_config()


@pytest.fixture(scope="module", params=["table1_voltage", "table2_charge"])
def model(request):
    return load_model(request.param)


def triangle(t, f_hz, amplitude):
    """The paper's filtered triangle (first three odd harmonics), peak = amplitude."""
    k = np.arange(3)
    h = 2 * k + 1
    series = np.sum(((-1.0) ** k / h**2)[:, None] * np.sin(h[:, None] * 2 * np.pi * f_hz * t[None, :]), axis=0)
    return amplitude * series / np.sum(1.0 / h**2)


def drive_signal(model, n=20000):
    """A realistic drive: the amplifier's output for a 37 Hz +-2 um target plus a step."""
    t = np.arange(n) / FS
    u = triangle(t, 37.0, 2.0) / model.dc_gain() + 1.0 / model.dc_gain() * (t > 0.1)
    return scipy.signal.sosfilt(model.split()[0].sos(FS), u)


def test_hysteresis_disabled_is_exactly_the_tube_part(model):
    truth = model.perturbed(resonance_shift=0.03, damping_scale=1.5, gain_error=-0.02)
    d = drive_signal(model)
    tube = TubeActuator(truth, FS, hysteresis_enabled=False)
    expected = scipy.signal.sosfilt(truth.split()[1].sos(FS, hold="foh"), d)
    assert np.array_equal(tube.process(d), expected)


def test_block_streaming_equals_one_shot_bit_for_bit(model):
    d = drive_signal(model)
    one = TubeActuator(model, FS, hysteresis_config=CONFIG).process(d)
    tube = TubeActuator(model, FS, hysteresis_config=CONFIG)
    parts = np.split(d, [1, 1024, 2048, 2049, 9999])
    assert np.array_equal(np.concatenate([tube.process(p) for p in parts]), one)
    tube.reset()
    assert np.array_equal(tube.process(d), one)


def test_dc_gain_preserved_with_hysteresis(model):
    # A slow +-2 um target: the large-signal (secant) gain of the chain is the table's DC gain.
    t = np.arange(int(2 * FS)) / FS
    d = scipy.signal.sosfilt(model.split()[0].sos(FS), triangle(t, 1.0, 2.0) / model.dc_gain())
    y = TubeActuator(model, FS, hysteresis_config=CONFIG).process(d)[int(FS):]
    assert np.max(y) == pytest.approx(2.0, abs=0.01)
    assert np.min(y) == pytest.approx(-2.0, abs=0.01)


def test_perturbed_gain_error_reaches_the_output():
    truth = load_model("table2_charge").perturbed(gain_error=0.1)
    tube = TubeActuator(truth, FS, hysteresis_enabled=False)
    q = np.full(20000, 1e-6)
    assert tube.process(q)[-1] == pytest.approx(1.1 * load_model("table2_charge").split()[1].dc_gain() * 1e-6,
                                                 rel=1e-3)


def test_hysteresis_file_is_read_and_checked(tmp_path):
    assert load_hysteresis_config("") == CONFIG
    with pytest.raises(ValueError, match="does not exist"):
        load_hysteresis_config(str(tmp_path / "missing.yaml"))
    bad = tmp_path / "bad.yaml"
    bad.write_text("- a list, not a mapping\n")
    with pytest.raises(ValueError, match="mapping"):
        load_hysteresis_config(str(bad))


def test_invalid_parameters():
    m = load_model("table1_voltage")
    with pytest.raises(ValueError, match="sample_rate_hz"):
        TubeActuator(m, 0.0)
    with pytest.raises(ValueError, match="PlantModel"):
        TubeActuator("table1_voltage", FS)
    with pytest.raises(ValueError, match="voltage_to_charge"):
        TubeActuator(m, FS, hysteresis_config={"charge_to_position": CONFIG["charge_to_position"]})
    with pytest.raises(ValueError, match="load_capacitance_f"):
        TubeActuator(m, FS, hysteresis_config=CONFIG, load_capacitance_f=-1.0)
    bad = {**CONFIG, "charge_to_position": {**CONFIG["charge_to_position"], "weights": [-1.0] * 10}}
    with pytest.raises(ValueError, match="non-negative"):
        TubeActuator(m, FS, hysteresis_config=bad)
    with pytest.raises(ValueError, match="NaN"):
        TubeActuator(m, FS, hysteresis_config=CONFIG).process([0.0, np.nan])
