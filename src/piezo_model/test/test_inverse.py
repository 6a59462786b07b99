"""Tests of the inverse feedforward's design (paper eqs. 6-8): the frequency response and its two-sided FIR."""

import numpy as np
import pytest
import scipy.optimize
import scipy.signal
from piezo_model.builders.feedforward import shipped_model_firs
from piezo_model.inverse import InverseFIR, input_weight, inverse_response, periodic_inverse, tracking_weight
from piezo_model.lti import load_model

FS_HZ = 63000.0
TABLES = ["table1_voltage", "table2_charge"]
PAPER_FREQUENCIES_HZ = [10, 25, 50, 75, 100, 125, 150, 175, 200, 225, 250]


def triangle(f_hz: float, offset_um: float = 0.0, n: int | None = None) -> np.ndarray:
    """One period (or n samples) of the paper's filtered +-2 um triangle at FS_HZ (its first three odd harmonics)."""
    n = int(round(FS_HZ / f_hz)) if n is None else n
    t = np.arange(n) / FS_HZ
    k = np.arange(3)
    h = 2 * k + 1
    y = np.sum(((-1.0) ** k / h**2)[:, None] * np.sin(h[:, None] * 2 * np.pi * f_hz * t[None, :]), axis=0)
    return 2.0 * y / np.sum(1.0 / h**2) + offset_um


@pytest.fixture(scope="module", params=TABLES)
def model(request):
    return load_model(request.param)


@pytest.fixture(scope="module")
def firs():
    """InverseFIR per (table, mode), designed once."""
    return shipped_model_firs(FS_HZ, input_weight_r=1e-4)


def _zoh_steady_state(model, u_period, n_periods):
    """Simulate the ZOH-discretised model with sosfilt over n_periods repeats; last period."""
    y = scipy.signal.sosfilt(model.sos(FS_HZ), np.tile(u_period, n_periods))
    return y[-len(u_period):]


# ------------------------------------------------------------------------------------ eq. 8
def test_eq8_equals_direct_minimisation_of_eq7(model):
    """u_opt of eq. 8 minimises J of eq. 7 frequency by frequency (real and imaginary parts of u)."""
    rng = np.random.default_rng(0)
    f = np.array([10.0, 213.0, 403.0, 2000.0, 5400.0])
    weights = dict(error_weight_q=2.0, input_weight_r=0.05, r_corner_hz=500.0, r_order=2)
    h = inverse_response(model, f, FS_HZ, "optimal_inverse", **weights)
    g = model.zoh_frequency_response(f, FS_HZ)
    q = tracking_weight(f, 2.0)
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
    y = triangle(75.0)
    u_opt = periodic_inverse(model, y, FS_HZ, mode="optimal_inverse", input_weight_r=0.0)
    u_exact = periodic_inverse(model, y, FS_HZ, mode="exact_inverse")
    assert np.max(np.abs(u_opt - u_exact)) <= 1e-12 * np.max(np.abs(u_exact))


def test_large_r_drives_u_to_zero(model):
    y = triangle(200.0)
    norms = [np.linalg.norm(periodic_inverse(model, y, FS_HZ, mode="optimal_inverse", input_weight_r=r))
             for r in np.logspace(-6, 4, 21)]
    assert np.all(np.diff(norms) < 0)
    assert norms[-1] < 1e-3 * norms[0]


def test_q_and_r_shapes():
    f = np.array([0.0, 1000.0, 2000.0, 4000.0])
    assert np.allclose(input_weight(f, 1e-3, 1000.0, 2), 1e-3 * (1 + (f / 1000.0) ** 4))
    assert np.array_equal(tracking_weight(f, 2.0), np.full(4, 2.0))   # Q is flat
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
    y_d = triangle(f_hz)
    u = periodic_inverse(model, y_d, FS_HZ, mode="exact_inverse")
    n_periods = int(np.ceil(1.2 * f_hz))          # 1.2 s: the slowest pole (-32 rad/s) has decayed
    y = _zoh_steady_state(model, u, n_periods)
    assert np.max(np.abs(y - y_d)) <= 1e-9 * 4.0
    # The continuous-model inverse is *not* exact on the sampled system (the ZOH delay).
    f = np.arange(len(y_d) // 2 + 1) * FS_HZ / len(y_d)
    u_cont = np.fft.irfft(np.fft.rfft(y_d) / model.frequency_response(f), len(y_d))
    assert np.max(np.abs(_zoh_steady_state(model, u_cont, n_periods) - y_d)) > 1e-4


def test_dc_gain_error_grows_toward_the_resonance():
    """DC-gain input, truth = model, steady state: the pure vibration error of the linear dynamics.

    The paper's voltage DC-gain column shows the same shape (Table 3): small at 10 Hz, a peak where the
    triangle's 3rd harmonic meets the 212 Hz mode (75 Hz), the largest near the mode itself (200-225 Hz).
    The values are the README's linear study through the graph (split amplifier/tube discretisation,
    16-bit ADC) within 15 %; here the whole table is ZOH-discretised and noise-free.
    """
    linear_study = {"table1_voltage": [0.3849, 1.159, 4.646, 22.06, 8.959, 13.37, 23.3, 47.42, 156.6, 194.6, 79.76],
                    "table2_charge": [0.3996, 1.202, 4.671, 19.86, 9.142, 13.82, 24.29, 50.32, 168.7, 174.1, 76.98]}
    for name in TABLES:
        m = load_model(name)
        errs = []
        for f_hz in PAPER_FREQUENCIES_HZ:
            y_d = triangle(f_hz)
            u = periodic_inverse(m, y_d, FS_HZ, mode="dc_gain")
            fk = np.arange(len(y_d) // 2 + 1) * FS_HZ / len(y_d)
            y = np.fft.irfft(m.zoh_frequency_response(fk, FS_HZ) * np.fft.rfft(u), len(y_d))  # steady state
            errs.append(100 * np.sqrt(np.mean((y - y_d) ** 2)) / 4.0)
        np.testing.assert_allclose(errs, linear_study[name], rtol=0.15)
        assert errs[0] < 0.5 and errs[3] > errs[4] and max(errs) == max(errs[8], errs[9]) > 150


# ---------------------------------------------------------------------------- FIR design
def test_fir_lengths_reflect_the_zeros(firs):
    assert set(firs) == {(name, mode) for name in TABLES for mode in ("dc_gain", "exact_inverse", "optimal_inverse")}
    assert all(fir.mode == mode for (_, mode), fir in firs.items())
    for name in TABLES:
        exact, opt = firs[name, "exact_inverse"], firs[name, "optimal_inverse"]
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
