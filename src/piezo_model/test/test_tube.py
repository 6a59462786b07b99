"""Tube actuator: exact linear limit, streaming, large-signal gain, the DC-accurate crossover, validation.

The Fig. 4 calibration itself is in piezo_experiments (``calibrate-hysteresis``).
"""

import numpy as np
import pytest
import scipy.signal
from piezo_model.amplifiers import DCAccurateChargeAmplifier
from piezo_model.drives import charge_crossover_hz
from piezo_model.hysteresis import PrandtlIshlinskii
from piezo_model.lti import load_model
from piezo_model.parameters import defaults
from piezo_model.tube import TubeActuator, crossover_low_pass_sos, default_hysteresis_config, load_hysteresis_config

FS = 63000.0
CONFIG = default_hysteresis_config()
C_L = CONFIG["load_capacitance_f"]
#: 1/(2 pi R_L C_L) of the amplifier node's defaults with drive_mode charge_dc_accurate (1.06 Hz).
F_C = charge_crossover_hz({**defaults("amplifier"), "drive_mode": "charge_dc_accurate"})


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


# ----------------------------------------------------------------------- DC-accurate charge drive (Fig. 1(b))
def loop_width_percent(y, u):
    """Output difference at the drive's last falling and rising zero crossings, % of the output's range."""
    rising = np.flatnonzero((u[:-1] < 0) & (u[1:] >= 0))[-1]
    falling = np.flatnonzero((u[:-1] > 0) & (u[1:] <= 0))[-1]
    return 100.0 * abs(y[falling] - y[rising]) / (np.max(y) - np.min(y))


def sine_widths(f_hz, periods=2):
    """Loop widths [%] of a full-range sine (133 V, or C_L x 133 V) of f_hz: voltage, charge, DC-accurate charge."""
    s = np.sin(2 * np.pi * f_hz * np.arange(int(periods * FS / f_hz)) / FS)
    charge = load_model("table2_charge")
    y = {"voltage": TubeActuator(load_model("table1_voltage"), FS).process(133.0 * s),
         "charge": TubeActuator(charge, FS).process(133.0 * C_L * s),
         "dc_accurate": TubeActuator(charge, FS, charge_crossover_hz=F_C).process(133.0 * C_L * s)}
    last = len(s) // periods   # the last period: the demagnetised start has passed
    return {k: loop_width_percent(v[-last:], s[-last:]) for k, v in y.items()}


def test_the_crossover_is_fig_1b_s_1_over_cs_rs():
    amp = DCAccurateChargeAmplifier(sample_rate_hz=FS)   # matched: C_s R_s = C_L R_L (eq. 5)
    assert 2 * np.pi * F_C == pytest.approx(1.0 / (amp.sense_capacitance_f * amp.sense_resistance_ohm), rel=1e-12)
    assert F_C == pytest.approx(1.061, abs=1e-3)
    # The load's R_L C_L sets it (the current divides there), not a mismatched R_s.
    mismatched = {**defaults("amplifier"), "drive_mode": "charge_dc_accurate", "time_constant_mismatch": 0.5}
    assert charge_crossover_hz(mismatched) == F_C
    for mode in ("voltage", "charge"):
        assert charge_crossover_hz({**defaults("amplifier"), "drive_mode": mode}) == 0.0


def test_the_crossover_low_pass_is_first_order_at_f_c():
    w = 2 * np.pi * np.array([0.0, F_C, 100 * F_C]) / FS
    h = scipy.signal.sosfreqz(crossover_low_pass_sos(F_C, FS), worN=w)[1]
    assert h[0] == pytest.approx(1.0, abs=1e-12)                       # voltage drive at DC
    assert abs(h[1]) == pytest.approx(2**-0.5, rel=1e-6)
    assert np.angle(h[1]) == pytest.approx(-np.pi / 4, abs=1e-6)
    assert abs(h[2]) == pytest.approx(0.01, rel=1e-3)                  # -20 dB/decade


def test_dc_accurate_charge_drive_has_voltage_hysteresis_below_its_crossover():
    slow = sine_widths(0.1)
    assert slow["voltage"] > 7.0
    assert slow["dc_accurate"] == pytest.approx(slow["voltage"], rel=0.1)  # 8.0 % vs 7.7 %: hysteresis returns
    assert slow["charge"] < 0.1 * slow["voltage"]                           # the classic chain: charge at DC too


def test_dc_accurate_charge_drive_has_charge_hysteresis_above_its_crossover():
    fast = sine_widths(10.0)
    assert fast["dc_accurate"] < 0.15 * fast["voltage"]
    # What is left of H_vq at 10 Hz is about a tenth (|LP_c| = 0.105), and mostly in phase.
    assert fast["charge"] < fast["dc_accurate"] < fast["charge"] + 0.4


def test_dc_accurate_block_streaming_equals_one_shot_bit_for_bit():
    charge = load_model("table2_charge")
    t = np.arange(60000) / FS
    d = drive_signal(charge, len(t)) + 1e-6 * np.sin(2 * np.pi * 0.7 * t)   # content across the crossover
    one = TubeActuator(charge, FS, charge_crossover_hz=F_C).process(d)
    tube = TubeActuator(charge, FS, charge_crossover_hz=F_C)
    parts = np.split(d, [1, 1024, 2048, 2049, 33333])
    assert np.array_equal(np.concatenate([tube.process(p) for p in parts]), one)
    tube.reset()
    assert np.array_equal(tube.process(d), one)
    assert not np.array_equal(one, TubeActuator(charge, FS).process(d))


def test_voltage_drive_and_the_classic_chain_are_untouched_by_the_crossover():
    voltage = load_model("table1_voltage")
    v = drive_signal(voltage)
    assert np.array_equal(TubeActuator(voltage, FS, charge_crossover_hz=F_C).process(v),
                          TubeActuator(voltage, FS).process(v))
    assert TubeActuator(voltage, FS, charge_crossover_hz=F_C).charge_crossover_hz == 0.0
    # Charge drive with f_c = 0: q -> H_qx -> T_c(s), as before the crossover existed.
    charge = load_model("table2_charge")
    q = drive_signal(charge)
    expected = scipy.signal.sosfilt(charge.split()[1].sos(FS, hold="foh"),
                                    PrandtlIshlinskii.from_config(CONFIG["charge_to_position"]).process(q))
    assert np.array_equal(TubeActuator(charge, FS, charge_crossover_hz=0.0).process(q), expected)
    # Without hysteresis there is nothing to split.
    assert np.array_equal(TubeActuator(charge, FS, hysteresis_enabled=False, charge_crossover_hz=F_C).process(q),
                          scipy.signal.sosfilt(charge.split()[1].sos(FS, hold="foh"), q))


def test_invalid_crossover():
    charge = load_model("table2_charge")
    for bad in (-1.0, np.nan, FS / 2):
        with pytest.raises(ValueError, match="charge_crossover_hz"):
            TubeActuator(charge, FS, charge_crossover_hz=bad)
    with pytest.raises(ValueError, match="voltage_to_charge"):
        TubeActuator(charge, FS, hysteresis_config={"charge_to_position": CONFIG["charge_to_position"]},
                     charge_crossover_hz=F_C)
