"""Prandtl-Ishlinskii operator: streaming, rate independence, normalisation, validation."""

import numpy as np
import pytest
from piezo_model.hysteresis import NUMBA_AVAILABLE, PrandtlIshlinskii, play_kernel, play_kernel_python

F = (np.arange(10) + 0.5) / 10
W = 0.7 ** np.arange(10)


def make(a0=2.0, x_ref=133.0):
    return PrandtlIshlinskii(F, W, a0, reference_amplitude=x_ref, unit="V")


def triangle(n_per_period, periods, amplitude):
    """Exact integer-phase triangle: sample k of a period is the same float at any n_per_period multiple."""
    k = np.arange(n_per_period * periods) % n_per_period
    phase = k / n_per_period  # correctly rounded, so k*m / (n*m) == k / n bit for bit
    return amplitude * np.where(phase < 0.25, 4 * phase, np.where(phase < 0.75, 2 - 4 * phase, 4 * phase - 4))


def test_block_streaming_equals_one_shot_bit_for_bit():
    rng = np.random.default_rng(1)
    x = np.cumsum(rng.standard_normal(5000)) * 5.0
    one = make().process(x)
    pi = make()
    parts = np.split(x, [1, 7, 1024, 1025, 3000])
    assert np.array_equal(np.concatenate([pi.process(p) for p in parts]), one)


def test_numba_kernel_matches_python_fallback():
    rng = np.random.default_rng(2)
    x = np.cumsum(rng.standard_normal(3000))
    pi = make(x_ref=20.0)
    out_a, out_b = np.empty_like(x), np.empty_like(x)
    s_a, s_b = np.zeros(10), np.zeros(10)
    play_kernel(x, pi.thresholds, pi.weights, pi.linear_weight, s_a, out_a)
    play_kernel_python(x, pi.thresholds, pi.weights, pi.linear_weight, s_b, out_b)
    assert np.array_equal(out_a, out_b) and np.array_equal(s_a, s_b)
    assert NUMBA_AVAILABLE == hasattr(play_kernel, "py_func")


def test_rate_independence_1hz_and_100hz():
    # Same triangle shape at 1 Hz and 100 Hz sampled at 10 kHz: 10000 and 100 samples per period.
    slow = triangle(10000, 3, 133.0)
    fast = triangle(100, 3, 133.0)
    assert np.array_equal(slow[::100], fast)
    y_slow, y_fast = make().process(slow), make().process(fast)
    # Plays are exact under monotone sub-sampling, so the loops coincide at every common input.
    assert np.array_equal(y_slow[::100], y_fast)


def test_unity_large_signal_gain_and_width():
    pi = make()
    x = triangle(4000, 3, 133.0)
    y = pi.process(x)
    assert np.max(y) == pytest.approx(133.0, rel=1e-12)
    assert np.min(y[4000:]) == pytest.approx(-133.0, rel=1e-12)
    assert pi.linear_weight + np.sum(pi.weights * (1 - F)) == pytest.approx(1.0, rel=1e-14)
    # Width at zero input: falling minus rising branch, against the closed form.
    last = y[-4000:]
    width = last[2000] - last[0]
    assert width == pytest.approx(pi.zero_input_width(), rel=1e-12)
    assert width == pytest.approx(2 * 133.0 * np.sum(pi.weights * np.minimum(F, 1 - F)), rel=1e-12)


def test_loop_is_widest_at_zero_and_pointed_at_the_ends():
    pi = make()
    x = triangle(4000, 3, 133.0)
    y = pi.process(x)
    grid = np.linspace(-120.0, 120.0, 13)
    rising = np.interp(grid, x[7000:9001], y[7000:9001])          # -A -> +A
    falling = np.interp(grid, x[5000:7001][::-1], y[5000:7001][::-1])  # +A -> -A
    gap = falling - rising
    assert np.argmax(gap) == 6 and gap[0] < 0.5 * gap[6] and gap[-1] < 0.5 * gap[6]
    # Pointed ends: all plays move just before the peak (index 5000), only a0 just after it.
    before, after = y[5000] - y[4999], y[5000] - y[5001]
    assert before / after == pytest.approx((pi.linear_weight + pi.weights.sum()) / pi.linear_weight, rel=1e-9)


def test_reset_and_state():
    pi = make()
    first = pi.process(triangle(400, 1, 100.0))
    assert np.any(pi.state != 0)
    pi.reset()
    assert np.all(pi.state == 0)
    assert np.array_equal(pi.process(triangle(400, 1, 100.0)), first)


def test_from_config_round_trip():
    pi = make()
    again = PrandtlIshlinskii.from_config(pi.to_config())
    x = triangle(500, 2, 90.0)
    np.testing.assert_allclose(again.process(x), make().process(x), rtol=1e-14, atol=1e-12)


@pytest.mark.parametrize("kwargs, message", [
    (dict(thresholds=[-0.1, 0.5], weights=[1, 1], linear_weight=1), "thresholds"),
    (dict(thresholds=[0.1, 1.0], weights=[1, 1], linear_weight=1), r"\[0, 1\)"),
    (dict(thresholds=[0.1, 0.5], weights=[1, -1], linear_weight=1), "non-negative"),
    (dict(thresholds=[0.1, np.nan], weights=[1, 1], linear_weight=1), "NaN"),
    (dict(thresholds=[0.1, 0.5], weights=[1, 1], linear_weight=np.nan), "linear_weight"),
    (dict(thresholds=[0.1, 0.5], weights=[1, 1], linear_weight=-1), "linear_weight"),
    (dict(thresholds=[0.1, 0.5], weights=[1], linear_weight=1), "same length"),
    (dict(thresholds=[0.1], weights=[0], linear_weight=0), "no gain"),
    (dict(thresholds=[0.1], weights=[1], linear_weight=1, reference_amplitude=0), "reference_amplitude"),
])
def test_invalid_parameters(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PrandtlIshlinskii(**kwargs)


def test_invalid_config_and_input():
    with pytest.raises(ValueError, match="missing"):
        PrandtlIshlinskii.from_config({"thresholds": [0.1]})
    with pytest.raises(ValueError, match="NaN"):
        make().process([0.0, np.nan])
