"""Tests of the trajectory generators (pure functions of the sample index)."""

import numpy as np
import pytest
from piezo_feedforward.trajectories import (
    ArbitraryWaveform,
    Chirp,
    FilteredTriangle,
    Multisine,
    Sine,
    make_trajectory,
)

FS_HZ = 63000.0
PAPER_FREQUENCIES_HZ = [10, 25, 50, 75, 100, 125, 150, 175, 200, 225, 250]


@pytest.mark.parametrize("f_hz", PAPER_FREQUENCIES_HZ)
def test_triangle_period_exact_and_peak_exactly_2um(f_hz):
    tri = FilteredTriangle(f_hz)
    assert tri.period_samples == 63000 // f_hz and 63000 % f_hz == 0
    y = tri.one_period()
    if tri.period_samples % 4 == 0:   # a sample falls on the peak (w t = pi / 2)
        assert abs(np.max(y) - 2.0) < 1e-12 and abs(np.min(y) + 2.0) < 1e-12
    else:
        assert 2.0 - 1e-3 < np.max(y) <= 2.0 and -2.0 <= np.min(y) < -2.0 + 1e-3
        fine = FilteredTriangle(f_hz, sample_rate_hz=4 * FS_HZ).one_period()
        assert abs(np.max(fine) - 2.0) < 1e-12 and abs(np.min(fine) + 2.0) < 1e-12
    assert y[0] == 0.0 and y[1] > 0  # starts at 0, rising
    # Exactly periodic, however far into the run (index reduced mod the period first).
    far = tri.samples(10**9 * tri.period_samples + 0, tri.period_samples)
    assert np.array_equal(far, y)
    assert tri.max_frequency_hz == 5 * f_hz


def test_triangle_spectrum_is_first_three_odd_harmonics():
    tri = FilteredTriangle(75.0)
    spec = np.fft.rfft(tri.one_period()) * 2 / tri.period_samples
    mags = np.abs(spec)
    scale = 2.0 / (1 + 1 / 9 + 1 / 25)
    assert mags[1] == pytest.approx(scale, rel=1e-12)
    assert mags[3] == pytest.approx(scale / 9, rel=1e-12)
    assert mags[5] == pytest.approx(scale / 25, rel=1e-12)
    others = np.delete(mags, [1, 3, 5])
    assert np.max(others) < 1e-12
    # sin with alternating sign: -1/9 on the 3rd harmonic.
    assert np.imag(spec[1]) < 0 and np.imag(spec[3]) > 0 and np.imag(spec[5]) < 0


def test_blocks_are_contiguous_and_reproducible():
    rng = np.random.default_rng(1)
    for traj in (FilteredTriangle(75.0, offset_um=0.5), Sine(33.3), FilteredTriangle(77.7),
                 Multisine(10, 1000, 20, period_samples=6300), Chirp(10, 500, 0.1)):
        whole = traj.samples(12345, 20000)
        sizes = rng.integers(0, 1300, 15)
        parts, n0 = [], 12345
        for n in sizes:
            parts.append(traj.samples(n0, int(n)))
            n0 += int(n)
        parts.append(traj.samples(n0, 12345 + 20000 - n0))
        assert np.array_equal(np.concatenate(parts), whole)
        assert np.array_equal(traj.samples(12345, 20000), whole)


def test_non_integer_period():
    # 77.77 Hz at 63 kS/s: 900000 / 1111 samples per cycle, a whole number only every 1111 cycles
    # (more than the 64 a period may span). (77.7 Hz has one: 30000 samples, 37 cycles.)
    tri = FilteredTriangle(77.77)
    assert tri.period_samples is None and tri.cycles_per_period == 1
    with pytest.raises(ValueError, match="no integer period"):
        tri.one_period()
    t = np.arange(100) / FS_HZ
    w = 2 * np.pi * 77.77 * t
    expected = 2.0 / (1 + 1 / 9 + 1 / 25) * (np.sin(w) - np.sin(3 * w) / 9 + np.sin(5 * w) / 25)
    assert np.allclose(tri.samples(0, 100), expected, atol=1e-12)


@pytest.mark.parametrize("kwargs, message", [
    (dict(frequency_hz=-1.0), "> 0"),
    (dict(frequency_hz=0.0), "> 0"),
    (dict(frequency_hz=float("nan")), "finite"),
    (dict(frequency_hz=75.0, harmonics=0), "harmonics"),
    (dict(frequency_hz=75.0, harmonics=2.5), "harmonics"),
    (dict(frequency_hz=7000.0), "Nyquist"),             # 5 x 7000 = 35 kHz > 31.5 kHz
    (dict(frequency_hz=75.0, harmonics=211), "Nyquist"),  # 421 x 75 = 31.575 kHz
    (dict(frequency_hz=75.0, sample_rate_hz=0.0), "sample_rate"),
])
def test_triangle_validation(kwargs, message):
    with pytest.raises(ValueError, match=message):
        FilteredTriangle(**kwargs)


def test_triangle_just_below_nyquist_accepted():
    assert FilteredTriangle(75.0, harmonics=210).max_frequency_hz == 419 * 75.0


def test_sine():
    s = Sine(100.0, amplitude_um=1.5, offset_um=0.25, phase_rad=0.3)
    n = np.arange(630)
    assert np.allclose(s.samples(0, 630), 1.5 * np.sin(2 * np.pi * 100 * n / FS_HZ + 0.3) + 0.25, atol=1e-13)
    assert s.period_samples == 630
    with pytest.raises(ValueError, match="Nyquist"):
        Sine(40000.0)


def test_multisine_lines_on_grid_and_periodic():
    ms = Multisine(10.0, 2000.0, 50, amplitude_um=1.0, period_samples=6300)
    y = ms.one_period()
    assert np.max(np.abs(y)) == pytest.approx(1.0, rel=1e-12)
    spec = np.abs(np.fft.rfft(y))
    on = np.zeros(len(spec), bool)
    on[ms.line_bins] = True
    assert len(ms.line_bins) == 50
    assert np.allclose(spec[on], spec[on][0], rtol=1e-9)         # flat amplitude spectrum
    assert np.max(spec[~on]) < 1e-10 * spec[on][0]                # no leakage: exactly periodic
    assert np.all((ms.line_frequencies_hz >= 10) & (ms.line_frequencies_hz <= 2000))
    assert np.array_equal(ms.samples(7 * 6300, 6300), y)
    assert ms.crest_factor < 2.0                                  # Schroeder phases
    rnd = Multisine(10.0, 2000.0, 50, frequency_resolution_hz=10.0, phases="random", seed=3)
    assert rnd.period_samples == 6300
    assert np.array_equal(rnd.one_period(), Multisine(10.0, 2000.0, 50, frequency_resolution_hz=10.0,
                                                      phases="random", seed=3).one_period())
    with pytest.raises(ValueError, match="grid lines"):
        Multisine(10.0, 20.0, 50, period_samples=6300)
    with pytest.raises(ValueError, match="Nyquist"):
        Multisine(10.0, 40000.0, 5)
    with pytest.raises(ValueError, match="phases"):
        Multisine(10.0, 100.0, 5, phases="zero")


def test_chirp():
    c = Chirp(10.0, 1000.0, 0.5, amplitude_um=1.0, method="linear")
    assert c.period_samples == 31500
    y = c.one_period()
    assert abs(y[0]) < 1e-12 and y[1] > 0
    assert np.max(np.abs(y)) <= 1.0 + 1e-12
    # Local zero-crossing rate rises from ~10 Hz to ~1000 Hz.
    late = y[-3150:]
    crossings = np.count_nonzero(np.diff(np.signbit(late)))
    assert 90 < crossings < 100        # ~2 x 950 Hz x 0.05 s
    assert np.array_equal(c.samples(31500, 100), y[:100])
    assert Chirp(10.0, 1000.0, 0.5).method == "logarithmic"
    with pytest.raises(ValueError, match="Nyquist"):
        Chirp(10.0, 40000.0, 1.0)
    with pytest.raises(ValueError, match="method"):
        Chirp(10.0, 100.0, 1.0, method="cubic")


def test_arbitrary_waveform_files(tmp_path):
    values = np.sin(2 * np.pi * np.arange(630) / 630)
    one = tmp_path / "one.csv"
    np.savetxt(one, values)
    two = tmp_path / "two.csv"
    t = np.arange(630) / FS_HZ
    two.write_text("time_s,value_um\n" + "\n".join(f"{float(a)!r},{float(b)!r}" for a, b in zip(t, values)))
    npy = tmp_path / "w.npy"
    np.save(npy, values)
    for path in (one, two, npy):
        w = ArbitraryWaveform(path)
        assert w.period_samples == 630
        assert np.allclose(w.samples(630 * 3, 630), values, atol=1e-15)
        assert w.max_frequency_hz == pytest.approx(100.0)
    wrong = tmp_path / "wrong.csv"
    wrong.write_text("\n".join(f"{float(a)!r},{float(b)!r}" for a, b in zip(t * 2, values)))
    with pytest.raises(ValueError, match="sample rate"):
        ArbitraryWaveform(wrong)
    with pytest.raises(ValueError, match="does not exist"):
        ArbitraryWaveform(tmp_path / "missing.csv")
    three = tmp_path / "three.npy"
    np.save(three, np.zeros((10, 3)))
    with pytest.raises(ValueError, match="columns"):
        ArbitraryWaveform(three)


def test_make_trajectory():
    assert isinstance(make_trajectory("triangle", frequency_hz=75.0), FilteredTriangle)
    assert isinstance(make_trajectory("sine", frequency_hz=75.0), Sine)
    assert isinstance(make_trajectory("multisine", f_min_hz=10, f_max_hz=100, n_lines=5), Multisine)
    assert isinstance(make_trajectory("chirp", f0_hz=10, f1_hz=100, duration_s=0.1), Chirp)
    with pytest.raises(ValueError, match="unknown trajectory kind"):
        make_trajectory("square", frequency_hz=75.0)
    with pytest.raises(ValueError, match="triangle"):
        make_trajectory("triangle", frequency=75.0)
    with pytest.raises(ValueError, match="non-negative"):
        make_trajectory("triangle", frequency_hz=75.0).samples(0, -1)
