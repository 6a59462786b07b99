"""Tube actuator: exact linear limit, streaming, calibration to Fig. 4, validation."""

import numpy as np
import pytest
import scipy.signal
from piezo_feedforward.lti_model import load_model
from piezo_plant_sim.tube import TubeActuator, default_hysteresis_config, filtered_triangle, run_dc_gain_experiment

FS = 63000.0
CONFIG = default_hysteresis_config()


@pytest.fixture(scope="module", params=["table1_voltage", "table2_charge"])
def model(request):
    return load_model(request.param)


def drive_signal(model, n=20000):
    """A realistic drive: the amplifier's output for a 37 Hz +-2 um target plus a step."""
    t = np.arange(n) / FS
    u = filtered_triangle(t, 37.0, 2.0) / model.dc_gain() + 1.0 / model.dc_gain() * (t > 0.1)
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
    res = run_dc_gain_experiment(model, CONFIG, frequency_hz=1.0, settle_periods=1, measure_periods=1)
    assert np.max(res.position_um) == pytest.approx(2.0, abs=0.01)
    assert np.min(res.position_um) == pytest.approx(-2.0, abs=0.01)


def test_perturbed_gain_error_reaches_the_output():
    truth = load_model("table2_charge").perturbed(gain_error=0.1)
    tube = TubeActuator(truth, FS, hysteresis_enabled=False)
    q = np.full(20000, 1e-6)
    assert tube.process(q)[-1] == pytest.approx(1.1 * load_model("table2_charge").split()[1].dc_gain() * 1e-6,
                                                 rel=1e-3)


def test_calibrated_fig4_widths():
    v = run_dc_gain_experiment(load_model("table1_voltage"), CONFIG)
    c = run_dc_gain_experiment(load_model("table2_charge"), CONFIG)
    assert 8.0 <= v.width_pct <= 9.6 and v.width_pct == pytest.approx(8.8, abs=0.05)
    assert 1.35 <= c.width_pct <= 1.65 and c.width_pct == pytest.approx(1.5, abs=0.02)
    # Linear dynamics alone (phase lag at 10 Hz) make about 1 % of the width.
    lin = run_dc_gain_experiment(load_model("table1_voltage"), hysteresis_enabled=False)
    assert 0.7 < lin.width_pct < 1.1
    # Table 3, voltage DC at 10 Hz: 3.009 % (not tuned for; noise-free simulation).
    assert 2.5 < v.rms_error_pct < 3.6


def test_experiment_independent_of_block_size():
    a = run_dc_gain_experiment(load_model("table1_voltage"), CONFIG, measure_periods=1)
    b = run_dc_gain_experiment(load_model("table1_voltage"), CONFIG, measure_periods=1, block=1024)
    assert np.array_equal(a.position_um, b.position_um)


def test_filtered_triangle_peak_and_crossings():
    t = np.arange(6300) / 63000.0
    y = filtered_triangle(t, 10.0, 2.0)
    assert np.max(y) == pytest.approx(2.0, rel=1e-12) and np.argmax(y) == 1575
    assert abs(y[0]) < 1e-15 and abs(y[3150]) < 1e-12 and y[1] > 0 > y[3151]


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
