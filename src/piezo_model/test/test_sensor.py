"""Inductive sensor: reproducible noise, rms, low-pass, quantisation, validation."""

import numpy as np
import pytest
from piezo_model.sensor import InductiveSensor


def test_block_streaming_equals_one_shot_bit_for_bit():
    x = np.sin(np.arange(30000) * 1e-3) * 3.0
    kw = dict(noise_rms_um=0.02, bandwidth_hz=5000.0, adc_bits=16, adc_full_scale_um=10.0, seed=42,
              sample_rate_hz=63000.0)
    one = InductiveSensor(**kw).process(x)
    s = InductiveSensor(**kw)
    parts = np.split(x, [1, 1024, 2048, 2049, 17000])
    assert np.array_equal(np.concatenate([s.process(p) for p in parts]), one)
    s.reset()
    assert np.array_equal(s.process(x), one)
    assert not np.array_equal(InductiveSensor(**{**kw, "seed": 43}).process(x), one)


def test_noise_rms():
    s = InductiveSensor(noise_rms_um=0.02, adc_bits=0, seed=1)
    e = s.process(np.zeros(100000))
    assert np.sqrt(np.mean(e**2)) == pytest.approx(0.02, rel=0.05)
    assert abs(np.mean(e)) < 0.02 * 5 / np.sqrt(1e5)


def test_defaults():
    s = InductiveSensor()
    assert (s.noise_rms_um, s.bandwidth_hz, s.adc_bits, s.adc_full_scale_um) == (0.02, 0.0, 16, 10.0)


def test_quantisation_step_and_clipping():
    s = InductiveSensor(noise_rms_um=0.0, adc_bits=12, adc_full_scale_um=10.0)
    step = 2 * 10.0 / 2**12
    assert s.quantisation_step_um == step
    y = s.process(np.linspace(-12.0, 12.0, 200001))
    levels = np.unique(y)
    np.testing.assert_allclose(np.diff(levels), step, rtol=1e-9)
    assert levels.size == 2**12
    assert levels[0] == -10.0 and levels[-1] == pytest.approx(10.0 - step)
    assert np.max(np.abs(y[np.abs(np.linspace(-12, 12, 200001)) < 9.9] - np.linspace(-12, 12, 200001)[
        np.abs(np.linspace(-12, 12, 200001)) < 9.9])) <= step / 2 + 1e-12


def test_disabled_stages_pass_through_exactly():
    x = np.random.default_rng(0).standard_normal(1000)
    assert np.array_equal(InductiveSensor(noise_rms_um=0.0, adc_bits=0).process(x), x)


def test_lowpass_bandwidth():
    fs, bw = 63000.0, 2000.0
    s = InductiveSensor(noise_rms_um=0.0, adc_bits=0, bandwidth_hz=bw, sample_rate_hz=fs)
    t = np.arange(63000) / fs
    y = s.process(np.sin(2 * np.pi * bw * t))[-31500:]
    assert np.sqrt(2 * np.mean(y**2)) == pytest.approx(1 / np.sqrt(2), rel=0.01)
    assert s.process(np.ones(5000))[-1] == pytest.approx(1.0, rel=1e-9)  # unity DC gain


@pytest.mark.parametrize("kwargs, message", [
    (dict(noise_rms_um=-0.1), "noise_rms_um"),
    (dict(noise_rms_um=np.nan), "noise_rms_um"),
    (dict(bandwidth_hz=-1.0), "bandwidth_hz"),
    (dict(bandwidth_hz=100.0), "sample_rate_hz"),
    (dict(bandwidth_hz=40000.0, sample_rate_hz=63000.0), "Nyquist"),
    (dict(adc_bits=3.5), "adc_bits"),
    (dict(adc_bits=-1), "adc_bits"),
    (dict(adc_full_scale_um=0.0), "adc_full_scale_um"),
])
def test_invalid_parameters(kwargs, message):
    with pytest.raises(ValueError, match=message):
        InductiveSensor(**kwargs)
