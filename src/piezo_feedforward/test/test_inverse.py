"""Tests of the inverse feedforward (paper eqs. 6-8) and its streaming FIR."""

import time

import numpy as np
import pytest
import scipy.optimize
import scipy.signal
from piezo_feedforward.inverse import (
    InverseFIR,
    StreamingInverse,
    crossfade,
    input_weight,
    inverse_response,
    periodic_inverse,
    predict_limits,
    stream_peaks,
    tracking_weight,
    transition_ramp,
)
from piezo_feedforward.lti_model import load_model
from piezo_feedforward.trajectories import FilteredTriangle

FS_HZ = 63000.0
TABLES = ["table1_voltage", "table2_charge"]
PAPER_FREQUENCIES_HZ = [10, 25, 50, 75, 100, 125, 150, 175, 200, 225, 250]


@pytest.fixture(scope="module", params=TABLES)
def model(request):
    return load_model(request.param)


@pytest.fixture(scope="module")
def firs():
    """InverseFIR per (table, mode), designed once (each takes ~20 ms)."""
    out = {}
    for name in TABLES:
        m = load_model(name)
        out[name, "exact"] = InverseFIR(m, FS_HZ, "exact_inverse")
        out[name, "optimal"] = InverseFIR(m, FS_HZ, "optimal_inverse", input_weight_r=1e-4)
        out[name, "dc"] = InverseFIR(m, FS_HZ, "dc_gain")
    return out


def _zoh_steady_state(model, u_period, n_periods):
    """Simulate the ZOH-discretised model with sosfilt over n_periods repeats; last period."""
    y = scipy.signal.sosfilt(model.sos(FS_HZ), np.tile(u_period, n_periods))
    return y[-len(u_period):]


# ------------------------------------------------------------------------------------ eq. 8
def test_eq8_equals_direct_minimisation_of_eq7(model):
    """u_opt of eq. 8 minimises J of eq. 7 frequency by frequency (real and imaginary parts of u)."""
    rng = np.random.default_rng(0)
    f = np.array([10.0, 213.0, 403.0, 2000.0, 5400.0])
    weights = dict(error_weight_q=2.0, input_weight_r=0.05, r_corner_hz=500.0, r_order=2, q_corner_hz=3000.0)
    h = inverse_response(model, f, FS_HZ, "optimal_inverse", **weights)
    g = model.zoh_frequency_response(f, FS_HZ)
    q = tracking_weight(f, 2.0, 3000.0)
    r = input_weight(f, 0.05, 500.0, 2)
    for i in range(len(f)):
        y_d = complex(*rng.normal(size=2))

        def cost(x, i=i, y_d=y_d):
            u = x[0] + 1j * x[1]
            return r[i] * abs(u) ** 2 + q[i] * abs(g[i] * u - y_d) ** 2   # eq. 7 integrand

        def residuals(x, i=i, y_d=y_d):   # J = sum of squares of these
            u = x[0] + 1j * x[1]
            e = np.sqrt(q[i]) * (g[i] * u - y_d)
            return [np.sqrt(r[i]) * x[0], np.sqrt(r[i]) * x[1], e.real, e.imag]

        def jacobian(x, i=i):
            sr, sq = np.sqrt(r[i]), np.sqrt(q[i])
            return [[sr, 0], [0, sr], [sq * g[i].real, -sq * g[i].imag], [sq * g[i].imag, sq * g[i].real]]

        best = scipy.optimize.least_squares(residuals, x0=np.zeros(2), jac=jacobian, method="lm",
                                            xtol=1e-15, ftol=1e-15, gtol=1e-15)
        u_opt = h[i] * y_d
        assert abs(best.x[0] + 1j * best.x[1] - u_opt) <= 1e-9 * abs(u_opt)
        assert cost([u_opt.real, u_opt.imag]) <= cost(best.x) * (1 + 1e-12)
        for du in (1e-3, 1e-3j):                              # and it is a strict minimum
            assert cost([(u_opt + du).real, (u_opt + du).imag]) > cost([u_opt.real, u_opt.imag])


def test_r_zero_equals_exact_inverse(model):
    f = np.linspace(0, FS_HZ / 2, 2001)
    h_opt = inverse_response(model, f, FS_HZ, "optimal_inverse", input_weight_r=0.0)
    h_exact = inverse_response(model, f, FS_HZ, "exact_inverse")
    assert np.allclose(h_opt, h_exact, rtol=1e-12, atol=0)
    assert np.allclose(h_exact * model.zoh_frequency_response(f, FS_HZ), 1.0, rtol=1e-12)
    y = FilteredTriangle(75.0).one_period()
    u_opt = periodic_inverse(model, y, FS_HZ, mode="optimal_inverse", input_weight_r=0.0)
    u_exact = periodic_inverse(model, y, FS_HZ, mode="exact_inverse")
    assert np.max(np.abs(u_opt - u_exact)) <= 1e-12 * np.max(np.abs(u_exact))


def test_large_r_drives_u_to_zero(model):
    y = FilteredTriangle(200.0).one_period()
    norms = [np.linalg.norm(periodic_inverse(model, y, FS_HZ, mode="optimal_inverse", input_weight_r=r))
             for r in np.logspace(-6, 4, 21)]
    assert np.all(np.diff(norms) < 0)
    assert norms[-1] < 1e-3 * norms[0]


def test_q_and_r_shapes():
    f = np.array([0.0, 1000.0, 2000.0, 4000.0])
    assert np.allclose(input_weight(f, 1e-3, 1000.0, 2), 1e-3 * (1 + (f / 1000.0) ** 4))
    assert np.allclose(tracking_weight(f, 2.0, 1000.0, 1), 2.0 / (1 + (f / 1000.0) ** 2))
    assert np.allclose(input_weight(f, 1e-3), 1e-3) and np.allclose(tracking_weight(f), 1.0)


def test_validation(model):
    with pytest.raises(ValueError, match="unknown inverse mode"):
        inverse_response(model, [1.0], FS_HZ, "magic")
    with pytest.raises(ValueError, match="input_weight_r"):
        inverse_response(model, [1.0], FS_HZ, "optimal_inverse", input_weight_r=-1.0)
    with pytest.raises(ValueError, match="error_weight_q"):
        inverse_response(model, [1.0], FS_HZ, "optimal_inverse", error_weight_q=0.0)
    with pytest.raises(ValueError, match="r_order"):
        inverse_response(model, [1.0], FS_HZ, "optimal_inverse", r_order=0)


# ------------------------------------------------------------------ exactness with ZOH truth
@pytest.mark.parametrize("f_hz", [75.0, 200.0])
def test_exact_inverse_through_zoh_model_reproduces_y_d(model, f_hz):
    """The key check: truth = model, u from the periodic exact inverse, ZOH simulation (sosfilt)
    in steady state gives back y_d to 1e-9 of the range."""
    y_d = FilteredTriangle(f_hz).one_period()
    u = periodic_inverse(model, y_d, FS_HZ, mode="exact_inverse")
    n_periods = int(np.ceil(1.2 * f_hz))          # 1.2 s: the slowest pole (-32 rad/s) has decayed
    y = _zoh_steady_state(model, u, n_periods)
    assert np.max(np.abs(y - y_d)) <= 1e-9 * 4.0
    # The continuous-model inverse is *not* exact on the sampled system (the ZOH delay).
    f = np.arange(len(y_d) // 2 + 1) * FS_HZ / len(y_d)
    u_cont = np.fft.irfft(np.fft.rfft(y_d) / model.frequency_response(f), len(y_d))
    assert np.max(np.abs(_zoh_steady_state(model, u_cont, n_periods) - y_d)) > 1e-4


def test_dc_gain_mode(model, firs):
    y = FilteredTriangle(75.0, offset_um=0.3).one_period()
    u = periodic_inverse(model, y, FS_HZ, mode="dc_gain")
    assert np.allclose(u, y / model.dc_gain(), rtol=1e-13, atol=1e-15)
    fir = firs[model.name, "dc"]
    assert fir.preview_samples == 0 and fir.tail_samples == 0
    assert fir.taps[0] == pytest.approx(1 / model.dc_gain(), rel=1e-12)
    s = StreamingInverse(fir)
    x = FilteredTriangle(75.0).samples(0, 4096)
    assert np.allclose(s.push(x), x / model.dc_gain(), rtol=1e-12, atol=1e-13)


def test_dc_gain_error_table():
    """Report (not assert): DC-gain rms error of Table 1, truth = model, no hysteresis."""
    rows = []
    for name in TABLES:
        m = load_model(name)
        errs = []
        for f_hz in PAPER_FREQUENCIES_HZ:
            y_d = FilteredTriangle(f_hz).one_period()
            u = periodic_inverse(m, y_d, FS_HZ, mode="dc_gain")
            fk = np.arange(len(y_d) // 2 + 1) * FS_HZ / len(y_d)
            y = np.fft.irfft(m.zoh_frequency_response(fk, FS_HZ) * np.fft.rfft(u), len(y_d))  # steady state
            errs.append(100 * np.sqrt(np.mean((y - y_d) ** 2)) / 4.0)
        rows.append((name, errs))
    print("\nDC-gain e_rms [% of 4 um], truth = model, steady state")
    print("f [Hz]   " + " ".join(f"{f:>7d}" for f in PAPER_FREQUENCIES_HZ))
    for name, errs in rows:
        print(f"{name:15s}" + " ".join(f"{e:7.2f}" for e in errs))
    assert all(np.isfinite(e).all() for _, e in rows)


# ---------------------------------------------------------------------------- FIR design
def test_fir_lengths_reflect_the_zeros(firs):
    for name in TABLES:
        exact, opt = firs[name, "exact"], firs[name, "optimal"]
        # NMP zeros: short anticausal part; lightly damped zeros: ~12 ms causal tail.
        assert 1 <= exact.preview_samples < 200 and exact.tail_samples > 5000
        # R > 0: mirror-image poles give an equally slow anticausal part.
        assert opt.preview_samples > 3000 and opt.tail_samples > 3000
        assert opt.latency_samples == opt.preview_samples
        assert opt.latency_s == pytest.approx(opt.preview_samples / FS_HZ)
        for fir, mode, kw in ((exact, "exact_inverse", {}), (opt, "optimal_inverse", {"input_weight_r": 1e-4})):
            f = np.array([0.0, 75.0, 213.0, 1000.0])
            h = inverse_response(load_model(name), f, FS_HZ, mode, **kw)
            assert np.allclose(fir.frequency_response(f), h, rtol=1e-6)
            print(f"\n{name} {mode}: preview {fir.preview_samples}, tail {fir.tail_samples}, "
                  f"taps {fir.n_taps}, grid {fir.grid_length}")


def test_fir_given_lengths(model):
    fir = InverseFIR(model, FS_HZ, "exact_inverse", preview_samples=10, tail_samples=100)
    assert (fir.preview_samples, fir.tail_samples, fir.n_taps) == (10, 100, 111)
    with pytest.raises(ValueError, match="preview_samples"):
        InverseFIR(model, FS_HZ, "exact_inverse", preview_samples=-1)


# ------------------------------------------------------------------------------ streaming
def _stream_all(fir, x, sizes):
    s = StreamingInverse(fir)
    out, pos, first = [], 0, None
    for n in sizes:
        chunk = s.push(x[pos:pos + n])
        if len(chunk):
            assert s.first_output_sample == (0 if first is None else first + sum(map(len, out)))
            first = s.first_output_sample if first is None else first
            out.append(chunk)
        pos += n
    assert pos == len(x)
    return np.concatenate(out), s


@pytest.mark.parametrize("name", TABLES)
@pytest.mark.parametrize("mode", ["exact", "optimal"])
@pytest.mark.parametrize("f_hz", [75.0, 200.0])
def test_streamed_equals_fft_reference(firs, name, mode, f_hz):
    fir = firs[name, mode]
    m = load_model(name)
    tri = FilteredTriangle(f_hz)
    p = tri.period_samples
    kw = {"input_weight_r": 1e-4} if mode == "optimal" else {}
    u_ref = periodic_inverse(m, tri.one_period(), FS_HZ, mode=fir.mode, **kw)
    n_in = fir.n_taps + 4 * p + 2048
    s = StreamingInverse(fir)
    u = np.concatenate([s.push(tri.samples(n0, 1024)) for n0 in range(0, n_in, 1024)])
    n = np.arange(len(u))
    steady = n >= fir.tail_samples          # past the held start-up
    assert np.count_nonzero(steady) >= p
    err = np.max(np.abs(u[steady] - u_ref[n[steady] % p]))
    assert err <= 1e-6 * np.max(np.abs(u_ref))
    # Aligned: output n covers input index n, output complete only up to input - preview.
    assert s.next_output_sample <= s.next_input_sample - fir.preview_samples


def test_streaming_block_sizes_do_not_matter(firs):
    fir = firs["table1_voltage", "optimal"]
    x = FilteredTriangle(200.0).samples(0, 60000) + 0.01 * np.random.default_rng(5).normal(size=60000)
    whole, _ = _stream_all(fir, x, [len(x)])
    rng = np.random.default_rng(7)
    sizes = []
    while sum(sizes) < len(x):
        sizes.append(int(min(rng.choice([0, 1, 7, 333, 1024, 5000, 17000]), len(x) - sum(sizes))))
    pieces, _ = _stream_all(fir, x, sizes)
    assert np.array_equal(pieces, whole)
    assert len(whole) == ((len(x) - fir.preview_samples) // 1024) * 1024


def test_streaming_hold_and_reset(firs):
    fir = firs["table2_charge", "exact"]
    s = StreamingInverse(fir, segment_samples=512, start_sample=1000)
    assert len(s.push(np.full(fir.preview_samples + 100, 0.7))) == 0   # not yet a whole segment
    out = s.push(np.full(1000, 0.7))
    assert s.first_output_sample == 1000
    # Held start: a constant input gives the constant DC response from the first sample on.
    assert np.allclose(out, 0.7 * np.sum(fir.taps), rtol=1e-12)
    assert np.sum(fir.taps) == pytest.approx(1 / load_model("table2_charge").dc_gain(), rel=1e-6)
    s.reset(0)
    assert s.next_output_sample == 0 and s.next_input_sample == 0
    with pytest.raises(ValueError, match="non-finite"):
        s.push([np.nan])


def test_streaming_throughput():
    """1 s at 100 kS/s through a ~20k-tap two-sided FIR, 1024-sample blocks."""
    fs = 100000.0
    fir = InverseFIR(load_model("table2_charge"), fs, "optimal_inverse", input_weight_r=1e-4)
    s = StreamingInverse(fir, segment_samples=1024)
    x = FilteredTriangle(200.0, sample_rate_hz=fs).samples(0, int(fs))
    t0 = time.perf_counter()
    for n0 in range(0, len(x), 1024):
        s.push(x[n0:n0 + 1024])
    elapsed = time.perf_counter() - t0
    print(f"\nthroughput: {fir.n_taps} taps (preview {fir.preview_samples}, tail {fir.tail_samples}), "
          f"1 s at 100 kS/s in {elapsed * 1e3:.1f} ms")
    assert fir.n_taps > 15000
    assert elapsed < 0.5


# ------------------------------------------------------------------------------ limits
def test_predict_limits_voltage_drive():
    fs, n = FS_HZ, 630          # 100 Hz fundamental
    t = np.arange(n) / fs
    u = 4.0 * np.sin(2 * np.pi * 100 * t) + 0.5 * np.sin(2 * np.pi * 3000 * t)
    c_l, g = 50e-9, 20.0
    res = predict_limits(u, fs, g, voltage_limit_v=200.0, current_limit_a=0.1, load_capacitance_f=c_l)
    assert res["peak_input_v"] == pytest.approx(np.max(np.abs(u)))
    i_peak = np.max(np.abs(c_l * g * (4 * 2 * np.pi * 100 * np.cos(2 * np.pi * 100 * t)
                                      + 0.5 * 2 * np.pi * 3000 * np.cos(2 * np.pi * 3000 * t))))
    assert res["peak_current_a"] == pytest.approx(i_peak, rel=1e-9)
    assert not res["voltage_exceeded"] and res["current_exceeded"] is False and res["warning"] == ""
    # Current limit below the 3 kHz harmonic's own current (9.4 mA) but above 100 Hz's (2.5 mA).
    res = predict_limits(u, fs, g, voltage_limit_v=200.0, current_limit_a=0.005, load_capacitance_f=c_l)
    assert res["current_exceeded"] and res["saturating_frequency_hz"] == pytest.approx(3000.0)
    assert res["saturating_quantity"] == "current" and "3000 Hz" in res["warning"]
    # Voltage: peak 20 x ~4.5 V; limit 85 V is exceeded by the sum, by no single harmonic (80, 10 V).
    res = predict_limits(u, fs, g, voltage_limit_v=85.0)
    assert res["voltage_exceeded"] and res["saturating_frequency_hz"] == pytest.approx(100.0)
    assert "largest contributor" in res["warning"] and res["peak_current_a"] is None


def test_predict_limits_charge_drive():
    n = 1260                    # 50 Hz, a sample on each peak
    u = 2.0 * np.sin(2 * np.pi * np.arange(n) / n)
    res = predict_limits(u, FS_HZ, 6.2e-7, voltage_limit_v=10.0, load_capacitance_f=100e-9, drive="charge")
    assert res["peak_charge_c"] == pytest.approx(2 * 6.2e-7, rel=1e-9)
    assert res["peak_output_v"] == pytest.approx(2 * 6.2e-7 / 100e-9, rel=1e-9)     # 12.4 V > 10 V
    assert res["peak_current_a"] == pytest.approx(2 * 6.2e-7 * 2 * np.pi * 50, rel=1e-9)
    assert res["voltage_exceeded"] and res["saturating_frequency_hz"] == pytest.approx(50.0)
    with pytest.raises(ValueError, match="drive"):
        predict_limits(u, FS_HZ, 1.0, drive="current")


# --------------------------------------------------------------------------- transitions
def test_transition_ramp():
    r = transition_ramp(0.0, 1.0, 0.01)
    steps = np.abs(np.diff(np.concatenate([[0.0], r, [1.0]])))
    assert np.max(steps) <= 0.01 + 1e-15 and np.all(np.diff(r) > 0)
    # Minimal: one sample fewer would step too far.
    m = len(r) - 1
    assert np.sin(np.pi / (2 * (m + 1))) > 0.01
    assert len(transition_ramp(0.0, 0.005, 0.01)) == 0
    assert np.all(np.diff(transition_ramp(1.0, -1.0, 0.1)) < 0)


def test_crossfade():
    rng = np.random.default_rng(2)
    old, new = rng.normal(size=3000), rng.normal(size=3000)
    whole = crossfade(old, new)
    assert abs(whole[0] - old[0]) < 1e-5 * 3 and abs(whole[-1] - new[-1]) < 1e-5 * 3
    parts = np.concatenate([crossfade(old[i:i + 1000], new[i:i + 1000], fade_position=i, fade_length=3000)
                            for i in range(0, 3000, 1000)])
    assert np.allclose(parts, whole, rtol=0, atol=1e-15)
    after = crossfade(old[:10], new[:10], fade_position=3000, fade_length=3000)
    assert np.array_equal(after, new[:10])
    before = crossfade(old[:10], new[:10], fade_position=-20, fade_length=3000)
    assert np.array_equal(before, old[:10])
    # Constant old and new: the step is bounded by |new - old| sin(pi / (2 (L + 1))).
    f = crossfade(np.zeros(100), np.ones(100))
    assert np.max(np.diff(np.concatenate([[0.0], f, [1.0]]))) <= np.sin(np.pi / 202) + 1e-15


def test_stream_peaks_reads_a_stretch_that_is_not_a_whole_period():
    # 10 Hz sine at 200 kS/s, 1.37 periods: the spectral (periodic) estimate sees the wrap-around
    # jump as a step; the stream estimate gives the sine's own peaks.
    fs, g, c_l, a = 200_000.0, 20.0, 15e-9, 5.0
    t = np.arange(int(1.37 * fs / 10)) / fs
    u = a * np.sin(2 * np.pi * 10 * t)
    res = stream_peaks(u, fs, g, voltage_limit_v=300.0, current_limit_a=0.1, load_capacitance_f=c_l)
    i_true = c_l * g * a * 2 * np.pi * 10
    assert res["peak_output_v"] == pytest.approx(g * a, rel=1e-6)
    assert res["peak_current_a"] == pytest.approx(i_true, rel=1e-3)
    assert res["warning"] == ""
    periodic = predict_limits(u, fs, g, voltage_limit_v=300.0, current_limit_a=0.1, load_capacitance_f=c_l)
    assert periodic["peak_current_a"] > 10 * i_true   # why the stream check must not use it


def test_stream_peaks_flags_a_step_and_charge_drive_current():
    fs, c_s, c_l = 63_000.0, 6.2e-7, 15e-9
    u = np.r_[np.zeros(100), np.ones(100)]          # 1 V step: q steps by C_s x 1 V in one sample
    res = stream_peaks(u, fs, c_s, voltage_limit_v=300.0, current_limit_a=0.1, load_capacitance_f=c_l,
                       drive="charge")
    assert res["peak_current_a"] == pytest.approx(c_s * fs, rel=1e-12)   # 39 mA
    assert not res["current_exceeded"]
    assert res["peak_output_v"] == pytest.approx(c_s / c_l, rel=1e-12)  # 41.3 V
    big = stream_peaks(10 * u, fs, c_s, current_limit_a=0.1, load_capacitance_f=c_l, drive="charge")
    assert big["current_exceeded"] and "A > limit 0.1 A" in big["warning"]
    with pytest.raises(ValueError, match="drive"):
        stream_peaks(u, fs, c_s, drive="current")


@pytest.mark.parametrize("segment", [1, 7, 37, 64])
def test_partitioned_streaming_equals_direct_convolution(segment):
    # Any taps, any segment size (one partition, many, segment > taps), any push sizes:
    # u[n] = sum_k h[k] y_d[n + preview - k] with y_d held at its first value before the start.
    from types import SimpleNamespace

    rng = np.random.default_rng(segment)
    preview, tail = 20, 16
    fir = SimpleNamespace(taps=rng.standard_normal(preview + tail + 1), preview_samples=preview, tail_samples=tail)
    y = rng.standard_normal(1500)
    s = StreamingInverse(fir, segment_samples=segment, start_sample=0)
    out, pos = [], 0
    for n in rng.integers(1, 90, size=400):
        out.append(s.push(y[pos:pos + n]))
        pos += n
        if pos >= len(y):
            break
    got = np.concatenate(out)
    ref = np.convolve(np.r_[np.full(tail, y[0]), y], fir.taps, mode="valid")
    assert len(got) == (len(ref) // segment) * segment and len(got) > 1000
    np.testing.assert_allclose(got, ref[:len(got)], rtol=0, atol=1e-12)
    assert s.next_output_sample == len(got)
