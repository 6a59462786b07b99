"""Property tests: the output limits hold for ANY input, in every drive mode and across blocks."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from piezo_model.amplifiers import DRIVE_MODES, make_amplifier
from piezo_model.limits import AmplifierLimits

REL_TOL = 1e-12

# Arbitrary float64, NaN/Inf/1e308 included, plus "physical" values so the linear
# part, not only the clamps, gets exercised.
any_float = st.floats(allow_nan=True, allow_infinity=True, width=64)
sane_float = st.floats(-20.0, 20.0)
samples = hnp.arrays(np.float64, st.integers(1, 400), elements=st.one_of(any_float, sane_float, sane_float))
alternating = st.builds(lambda n, a: a * (-1.0) ** np.arange(n), st.integers(1, 300),
                        st.sampled_from([1e300, 1e6, 50.0, 5.0, math.inf]))
signals = st.one_of(samples, alternating)
# 10 kHz: slew rarely binds; 1 MHz: 6.7 V (0.1 uC) per sample binds on every overdrive.
rates = st.sampled_from([10e3, 1e6])
limit_sets = st.sampled_from([AmplifierLimits(), AmplifierLimits(10.0, 1e-3, 1e-6)])


def check_limits(amp, y_all, y_prev=0.0):
    assert np.all(np.isfinite(y_all))
    assert np.all(np.abs(y_all) <= amp.output_limit)
    steps = np.abs(np.diff(np.concatenate([[y_prev], y_all])))
    assert np.all(steps <= amp.slew_limit_per_sample * (1 + REL_TOL))


@pytest.mark.parametrize("mode", DRIVE_MODES)
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(x=signals, rate=rates, limits=limit_sets, data=st.data())
def test_output_within_limits_for_any_input(mode, x, rate, limits, data):
    amp = make_amplifier(mode, sample_rate_hz=rate, limits=limits)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(x)), max_size=6), label="cuts"))
    outs, n_nonfinite, n_done = [], 0, 0
    for block in np.split(x, cuts):
        y, stats = amp.process(block)
        assert len(y) == len(block) == stats.n_samples
        outs.append(y)
        n_nonfinite += stats.nonfinite_replaced
    y_all = np.concatenate(outs)
    check_limits(amp, y_all)
    assert n_nonfinite == np.count_nonzero(~np.isfinite(x))
    assert amp.last_output == (y_all[-1] if len(y_all) else 0.0)
    # The filter state stayed finite: a sane tail gives a finite, limited output too.
    n_done = len(y_all)
    y_tail, _ = amp.process(np.linspace(-1, 1, 50))
    assert np.all(np.isfinite(amp._filter.zi))
    check_limits(amp, y_tail, y_all[-1] if n_done else 0.0)
    # And the one-shot run is the same bit for bit.
    one = make_amplifier(mode, sample_rate_hz=rate, limits=limits)
    assert np.array_equal(one.process(x)[0], y_all)


@pytest.mark.parametrize("mode", DRIVE_MODES)
@settings(max_examples=30, deadline=None)
@given(x=signals, rate=rates, n_samples=st.integers(1, 5000))
def test_ramp_to_zero_respects_slew_and_ends_at_zero(mode, x, rate, n_samples):
    amp = make_amplifier(mode, sample_rate_hz=rate)
    y, _ = amp.process(x)
    y0 = amp.last_output
    ramp = amp.ramp_to_zero(n_samples)
    assert amp.last_output == 0.0
    if y0 == 0.0:
        assert len(ramp) == 0
        return
    assert ramp[-1] == 0.0 and len(ramp) >= n_samples
    check_limits(amp, ramp, y0)
    assert np.all(np.abs(ramp) <= abs(y0))  # monotone toward zero, no overshoot
    assert np.all(np.diff(np.abs(np.concatenate([[y0], ramp]))) <= 0)
