"""The period of a periodic trajectory is its smallest whole-sample repeat (k cycles of f).

At 62 500 S/s (the NI card's 1e8 / 1600) 75 Hz has 833.33 samples per cycle: the trajectory
repeats exactly every 3 cycles, 2500 samples. At 63 000 S/s every Table 3 frequency has a whole
cycle, k = 1, and the samples are those of the one-cycle formula, bit for bit.
"""

import numpy as np
import pytest
from piezo_feedforward.generator import GeneratorCore
from piezo_feedforward.trajectories import (
    FilteredTriangle,
    Ramp,
    Sine,
    Staircase,
    whole_sample_repeat,
)
from piezo_model.inverse import inverse_response, periodic_inverse
from piezo_model.lti import load_model
from piezo_model.parameters import defaults

CARD_RATE_HZ = 62500.0
SIM_RATE_HZ = 63000.0
TABLE3_FREQUENCIES_HZ = [10, 25, 50, 75, 100, 125, 150, 175, 200, 225, 250]

# (f, L samples, k cycles) at 62 500 S/s: L = k fs / f, k the smallest that makes it whole.
CARD_REPEATS = [(75.0, 2500, 3), (200.0, 625, 2), (175.0, 2500, 7), (150.0, 1250, 3), (225.0, 2500, 9),
                (250.0, 250, 1), (100.0, 625, 1)]


@pytest.mark.parametrize("f_hz, length, cycles", CARD_REPEATS)
def test_repeat_is_the_fewest_whole_cycles_on_the_sample_grid(f_hz, length, cycles):
    assert whole_sample_repeat(f_hz, CARD_RATE_HZ) == (length, cycles)
    for traj in (FilteredTriangle(f_hz, sample_rate_hz=CARD_RATE_HZ), Sine(f_hz, sample_rate_hz=CARD_RATE_HZ),
                 Ramp(f_hz, sample_rate_hz=CARD_RATE_HZ), Staircase(f_hz, steps=8, sample_rate_hz=CARD_RATE_HZ)):
        assert (traj.period_samples, traj.cycles_per_period) == (length, cycles)
        assert len(traj.one_period()) == length


@pytest.mark.parametrize("f_hz, length, cycles", CARD_REPEATS[:3])
def test_samples_repeat_exactly_every_period_however_far(f_hz, length, cycles):
    tri = FilteredTriangle(f_hz, offset_um=0.25, sample_rate_hz=CARD_RATE_HZ)
    first = tri.samples(0, 3 * length)
    for start in (length, 7 * length, 10**9 * length):
        assert np.array_equal(tri.samples(start, 3 * length), first)
    # ... and not before: a shorter shift by whole samples does not repeat it (the period is the smallest).
    shorter = [s for s in range(1, length) if np.array_equal(tri.samples(s, length), first[:length])]
    assert shorter == []


@pytest.mark.parametrize("f_hz, length, cycles", CARD_REPEATS[:3])
def test_one_cycle_is_still_one_over_f(f_hz, length, cycles):
    fs = CARD_RATE_HZ
    sine = Sine(f_hz, sample_rate_hz=fs)
    n = np.arange(4 * length)
    y = sine.samples(0, len(n))
    assert np.max(np.abs(y - 2.0 * np.sin(2 * np.pi * f_hz * n / fs))) < 1e-11
    # Rising zero crossings (linear interpolation) at j fs / f: k of them per period, 1 / f apart.
    i = np.flatnonzero((y[:-1] < 0) & (y[1:] >= 0))
    at = i + (-y[i]) / (y[i + 1] - y[i])
    expected = np.arange(1, len(at) + 1) * fs / f_hz
    assert len(at) == 4 * cycles - 1 and np.max(np.abs(at - expected)) < 1e-3
    # The triangle's peaks (+2 um at a quarter cycle): the top sample of each cycle is the one nearest
    # (j + 1/4) fs / f.
    tri = FilteredTriangle(f_hz, sample_rate_hz=fs).samples(0, length)
    cycle = fs / f_hz
    for j in range(cycles):
        lo, hi = int(np.ceil(j * cycle)), int(np.floor((j + 1) * cycle))
        top = lo + int(np.argmax(tri[lo:hi + 1]))
        assert abs(top - (j + 0.25) * cycle) <= 0.5


@pytest.mark.parametrize("f_hz", TABLE3_FREQUENCIES_HZ)
def test_integer_period_rates_keep_one_cycle_and_the_same_samples(f_hz):
    period = 63000 // f_hz
    assert whole_sample_repeat(f_hz, SIM_RATE_HZ) == (period, 1)
    idx = np.arange(-3 * period, 5 * period, dtype=np.int64) + 10**7 * period
    old_cycles = np.mod(idx, period) / period      # the one-cycle formula before the repeat
    for traj in (FilteredTriangle(f_hz, offset_um=0.1), Sine(f_hz, phase_rad=0.3), Ramp(f_hz),
                 Staircase(f_hz, steps=6)):
        assert (traj.period_samples, traj.cycles_per_period) == (period, 1)
        assert np.array_equal(traj._cycles(idx), old_cycles)
    tri = FilteredTriangle(f_hz, offset_um=0.1)
    old = np.sin(np.multiply.outer(2 * np.pi * old_cycles, tri._orders)) @ tri._coeffs + 0.1
    assert np.array_equal(tri.samples(int(idx[0]), len(idx)), old)


@pytest.mark.parametrize("table", ["table1_voltage", "table2_charge"])
def test_periodic_inverse_of_a_three_cycle_repeat_is_the_one_cycle_inverse(table):
    """U = H Y_d on the 3-cycle repeat's grid equals the inverse of each harmonic at its own frequency."""
    model = load_model(table)
    params = dict(mode="optimal_inverse", input_weight_r=1e-4)

    def harmonic_inverse(f_hz, fs, n):
        """sum_h A_h |H(f_h)| sin(2 pi f_h t + arg H(f_h)) at t = n / fs, from the triangle's series (eq. 8)."""
        tri = FilteredTriangle(f_hz, sample_rate_hz=fs)
        f_h = tri._orders * f_hz
        h = inverse_response(model, f_h, fs, **params)
        t = n / fs
        return np.sin(2 * np.pi * np.multiply.outer(t, f_h) + np.angle(h)) @ (tri._coeffs * np.abs(h))

    for fs, f_hz in ((CARD_RATE_HZ, 75.0), (SIM_RATE_HZ, 75.0)):
        tri = FilteredTriangle(f_hz, sample_rate_hz=fs)
        u = periodic_inverse(model, tri.one_period(), fs, **params)
        ref = harmonic_inverse(f_hz, fs, np.arange(tri.period_samples))
        assert np.max(np.abs(u - ref)) < 1e-9 * np.max(np.abs(ref))
        # Only the trajectory's harmonics: bins k, 3k, 5k of the k-cycle grid.
        spec = np.abs(np.fft.rfft(u))
        lines = np.array([1, 3, 5]) * tri.cycles_per_period
        assert np.max(np.delete(spec, lines)) < 1e-9 * np.max(spec)


@pytest.mark.parametrize("fs, f_hz, length, cycles", [(CARD_RATE_HZ, 75.0, 2500, 3), (CARD_RATE_HZ, 175.0, 2500, 7),
                                                     (SIM_RATE_HZ, 75.0, 840, 1)])
def test_generator_announces_the_repeat_and_the_trajectory_frequency(fs, f_hz, length, cycles):
    """TrajectoryInfo: period_samples = the repeat, frequency_hz = f; round(P f / fs) = the cycles."""
    gen = GeneratorCore({**defaults("trajectory_generator"), "sample_rate_hz": fs, "frequency_hz": f_hz}, 0)
    info = gen.describe()
    assert (info.period_samples, info.frequency_hz) == (length, f_hz)
    assert round(info.period_samples * info.frequency_hz / info.sample_rate) == cycles
    first, y = gen.next_block()
    assert first == 0 and np.array_equal(y, FilteredTriangle(f_hz, sample_rate_hz=fs).samples(0, len(y)))
