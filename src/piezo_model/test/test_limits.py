"""What an amplifier input asks of the amplifier: periodic (spectral) and streamed (time-domain) peaks."""

import math

import numpy as np
import pytest
from piezo_model.limits import AmplifierLimits, DriveLimits, predict_limits, stream_peaks

FS_HZ = 63000.0


def voltage(g=20.0, v=200.0, i=0.1, c=50e-9, input_range=math.inf):
    return DriveLimits("voltage", g, AmplifierLimits(v, i, c), input_range)


def test_predict_limits_voltage_drive():
    fs, n = FS_HZ, 630          # 100 Hz fundamental
    t = np.arange(n) / fs
    u = 4.0 * np.sin(2 * np.pi * 100 * t) + 0.5 * np.sin(2 * np.pi * 3000 * t)
    c_l, g = 50e-9, 20.0
    res = predict_limits(u, fs, voltage(g, 200.0, 0.1, c_l))
    assert res["peak_input_v"] == pytest.approx(np.max(np.abs(u)))
    i_peak = np.max(np.abs(c_l * g * (4 * 2 * np.pi * 100 * np.cos(2 * np.pi * 100 * t)
                                      + 0.5 * 2 * np.pi * 3000 * np.cos(2 * np.pi * 3000 * t))))
    assert res["peak_current_a"] == pytest.approx(i_peak, rel=1e-9)
    assert not res["voltage_exceeded"] and res["current_exceeded"] is False and res["warning"] == ""
    # Current limit below the 3 kHz harmonic's own current (9.4 mA) but above 100 Hz's (2.5 mA).
    res = predict_limits(u, fs, voltage(g, 200.0, 0.005, c_l))
    assert res["current_exceeded"] and res["saturating_frequency_hz"] == pytest.approx(3000.0)
    assert res["saturating_quantity"] == "current" and "3000 Hz" in res["warning"]
    # Voltage: peak 20 x ~4.5 V; limit 85 V is exceeded by the sum, by no single harmonic (80, 10 V).
    res = predict_limits(u, fs, voltage(g, 85.0, 100.0, c_l))
    assert res["voltage_exceeded"] and res["saturating_frequency_hz"] == pytest.approx(100.0)
    assert "largest contributor" in res["warning"]
    # The DAQ's range: |u| up to 4.5 V, a +-4 V AO range is exceeded by the 100 Hz line itself.
    res = predict_limits(u, fs, voltage(g, 300.0, 100.0, c_l, input_range=4.0))
    assert res["input_exceeded"] and res["saturating_quantity"] == "input" and "input" in res["warning"]


def test_predict_limits_charge_drive():
    n = 1260                    # 50 Hz, a sample on each peak
    u = 2.0 * np.sin(2 * np.pi * np.arange(n) / n)
    res = predict_limits(u, FS_HZ, DriveLimits("charge", 6.2e-7, AmplifierLimits(10.0, 0.1, 100e-9)))
    assert res["peak_charge_c"] == pytest.approx(2 * 6.2e-7, rel=1e-9)
    assert res["peak_output_v"] == pytest.approx(2 * 6.2e-7 / 100e-9, rel=1e-9)     # 12.4 V > 10 V
    assert res["peak_current_a"] == pytest.approx(2 * 6.2e-7 * 2 * np.pi * 50, rel=1e-9)
    assert res["voltage_exceeded"] and res["saturating_frequency_hz"] == pytest.approx(50.0)
    with pytest.raises(ValueError, match="drive_quantity"):
        DriveLimits("current", 1.0)


def test_stream_peaks_reads_a_stretch_that_is_not_a_whole_period():
    # 10 Hz sine at 200 kS/s, 1.37 periods: the spectral (periodic) estimate sees the wrap-around
    # jump as a step; the stream estimate gives the sine's own peaks.
    fs, g, c_l, a = 200_000.0, 20.0, 15e-9, 5.0
    t = np.arange(int(1.37 * fs / 10)) / fs
    u = a * np.sin(2 * np.pi * 10 * t)
    lim = voltage(g, 300.0, 0.1, c_l)
    res = stream_peaks(u, fs, lim)
    i_true = c_l * g * a * 2 * np.pi * 10
    assert res["peak_output_v"] == pytest.approx(g * a, rel=1e-6)
    assert res["peak_current_a"] == pytest.approx(i_true, rel=1e-3)
    assert res["warning"] == ""
    periodic = predict_limits(u, fs, lim)
    assert periodic["peak_current_a"] > 10 * i_true   # why the stream check must not use it


def test_stream_peaks_flags_a_step_and_charge_drive_current():
    fs, c_s, c_l = 63_000.0, 6.2e-7, 15e-9
    u = np.r_[np.zeros(100), np.ones(100)]          # 1 V step: q steps by C_s x 1 V in one sample
    lim = DriveLimits("charge", c_s, AmplifierLimits(300.0, 0.1, c_l))
    res = stream_peaks(u, fs, lim)
    assert res["peak_current_a"] == pytest.approx(c_s * fs, rel=1e-12)   # 39 mA
    assert not res["current_exceeded"]
    assert res["peak_output_v"] == pytest.approx(c_s / c_l, rel=1e-12)  # 41.3 V
    big = stream_peaks(10 * u, fs, lim)
    assert big["current_exceeded"] and "A > limit 0.1 A" in big["warning"]


def test_amplifier_limits_refuse_what_is_not_a_limit():
    with pytest.raises(ValueError, match="output_voltage_limit_v"):
        AmplifierLimits(output_voltage_limit_v=math.inf)
    with pytest.raises(ValueError, match="load_capacitance_f"):
        AmplifierLimits(load_capacitance_f=0.0)
    lim = AmplifierLimits()
    assert lim.slew_rate_limit_v_per_s == pytest.approx(0.1 / 15e-9)
    assert lim.charge_limit_c == pytest.approx(15e-9 * 300.0)
