"""Amplifier emulation against the paper's eqs. 1-5 and Tables 1-2, plus streaming and limits."""

import math

import control
import numpy as np
import pytest
import scipy.signal
from piezo_model.amplifiers import (
    DRIVE_MODES,
    TABLE1_AMPLIFIER_POLES_RAD_S,
    TABLE2_LOOP_POLES_RAD_S,
    BlockStats,
    ChargeAmplifier,
    DCAccurateChargeAmplifier,
    VoltageAmplifier,
    from_model,
    make_amplifier,
)
from piezo_model.limits import AmplifierLimits
from piezo_model.lti import load_model, zoh_sos

FS_HZ = 10e3
C_S = 6.2e-7
C_L = 15e-9
R_L = 10e6
FREQS_HZ = np.array([0.1, 1.0, 10.0, 100.0])


def loop(s):
    """L(s), unity DC gain, Table 2 amplifier pole pair."""
    p = np.asarray(TABLE2_LOOP_POLES_RAD_S)
    return np.real(np.prod(-p)) / ((s - p[0]) * (s - p[1]))


def eq2(s):
    return C_S * s / (s + 1 / (R_L * C_L)) * loop(s)


def eq4(s, m):
    r_s = C_L * R_L * (1 + m) / C_S
    return C_S * (s + 1 / (C_S * r_s)) / s * s / (s + 1 / (R_L * C_L)) * loop(s)


def sine_response(amp, f_hz, settle_s, amplitude=1.0):
    """Complex gain measured from a long simulated sine (integer periods after settling)."""
    fs = amp.sample_rate_hz
    n_settle = int(round(settle_s * fs))
    n_period = int(round(fs / f_hz))
    n_fit = n_period * max(1, int(round(0.05 * f_hz)) or 1)
    t = np.arange(n_settle + n_fit) / fs
    y, stats = amp.process(amplitude * np.sin(2 * np.pi * f_hz * t))
    assert not stats.any_limited
    tt, yy = t[n_settle:], y[n_settle:]
    basis = np.column_stack([np.sin(2 * np.pi * f_hz * tt), np.cos(2 * np.pi * f_hz * tt)])
    (a, b), *_ = np.linalg.lstsq(basis, yy, rcond=None)
    return (a + 1j * b) / amplitude


# ------------------------------------------------------------------------ defaults / models
def test_default_poles_are_the_tables_amplifier_poles():
    for name, poles in (("table1_voltage", TABLE1_AMPLIFIER_POLES_RAD_S), ("table2_charge", TABLE2_LOOP_POLES_RAD_S)):
        amp_part = load_model(name).split()[0]
        np.testing.assert_allclose(np.sort_complex(amp_part.poles), np.sort_complex(np.asarray(poles)), rtol=0)


def test_default_limits_and_slew():
    lim = AmplifierLimits()
    assert (lim.output_voltage_limit_v, lim.output_current_limit_a, lim.load_capacitance_f) == (300.0, 0.1, 15e-9)
    assert lim.slew_rate_limit_v_per_s == pytest.approx(6.6667e6, rel=1e-4)  # 6.7 V/us
    assert lim.charge_limit_c == pytest.approx(4.5e-6)
    v = VoltageAmplifier(sample_rate_hz=FS_HZ)
    q = ChargeAmplifier(sample_rate_hz=FS_HZ)
    assert v.output_limit == 300.0 and v.slew_limit_per_sample == pytest.approx(0.1 / 15e-9 / FS_HZ, rel=1e-15)
    assert q.output_limit == pytest.approx(4.5e-6) and q.slew_limit_per_sample == pytest.approx(0.1 / FS_HZ)
    assert (v.output_unit, v.output_quantity, q.output_unit, q.output_quantity) == ("V", "voltage", "C", "charge")
    assert ChargeAmplifier(sample_rate_hz=FS_HZ).corner_frequency_hz == pytest.approx(1.061, rel=1e-3)


@pytest.mark.parametrize("kwargs", [dict(output_voltage_limit_v=0), dict(output_voltage_limit_v=-5),
                                    dict(output_current_limit_a=math.inf), dict(load_capacitance_f=math.nan),
                                    dict(output_current_limit_a="x")])
def test_limits_validation(kwargs):
    with pytest.raises(ValueError):
        AmplifierLimits(**kwargs)


def test_parameter_validation():
    with pytest.raises(ValueError, match="drive_mode"):
        make_amplifier("current", sample_rate_hz=FS_HZ)
    with pytest.raises(ValueError, match="voltage drive"):
        from_model(load_model("table1_voltage"), "charge", FS_HZ)
    with pytest.raises(ValueError, match="same C_L"):
        ChargeAmplifier(load_capacitance_f=20e-9, sample_rate_hz=FS_HZ)
    with pytest.raises(ValueError, match="time_constant_mismatch"):
        DCAccurateChargeAmplifier(time_constant_mismatch=-1.0, sample_rate_hz=FS_HZ)
    with pytest.raises(ValueError, match="sample_rate_hz"):
        VoltageAmplifier(sample_rate_hz=0)
    with pytest.raises(ValueError, match="one-dimensional"):
        VoltageAmplifier(sample_rate_hz=FS_HZ).process(np.zeros((2, 2)))


def test_make_amplifier_and_from_model_agree():
    for mode, cls in zip(DRIVE_MODES, (VoltageAmplifier, ChargeAmplifier, DCAccurateChargeAmplifier)):
        name = "table1_voltage" if mode == "voltage" else "table2_charge"
        model = load_model(name)
        a = make_amplifier(mode, sample_rate_hz=FS_HZ)
        b = from_model(model.split()[0], mode, FS_HZ)
        c = make_amplifier(mode, name, FS_HZ)
        d = cls(sample_rate_hz=FS_HZ)
        assert type(a) is cls and a.drive_mode == mode
        for other in (b, c, d):
            np.testing.assert_allclose(a.sos, other.sos, rtol=1e-12, atol=0)


# ------------------------------------------------------------------------ voltage mode
def test_voltage_linear_part_is_table1_amplifier_zoh():
    amp_part = load_model("table1_voltage").split()[0]
    ref_sos = zoh_sos(amp_part.zeros, amp_part.poles, amp_part.gain, FS_HZ)
    v = VoltageAmplifier(sample_rate_hz=FS_HZ)
    np.testing.assert_allclose(v.sos, ref_sos, rtol=1e-12, atol=0)
    x = np.random.default_rng(1).uniform(-1, 1, 5000)  # |v| <= 20 V, slew <= 40 V/sample: no limit
    y, stats = v.process(x)
    assert stats == BlockStats(n_samples=5000)
    np.testing.assert_allclose(y, scipy.signal.sosfilt(ref_sos, x), rtol=1e-12, atol=1e-12)
    assert v.dc_gain() == pytest.approx(20.0, rel=1e-14)


def test_voltage_sine_response():
    v = VoltageAmplifier(sample_rate_hz=FS_HZ)
    for f in FREQS_HZ[1:]:
        v.reset()
        h = sine_response(v, f, settle_s=0.01)
        hc = v.frequency_response(f)[0]
        assert abs(h) == pytest.approx(abs(hc), rel=1e-3)
        assert abs(h) == pytest.approx(abs(v.zoh_frequency_response(f)[0]), rel=1e-6)


# ------------------------------------------------------------------------ eq. 2
def test_classic_transfer_function_is_eq2():
    q = ChargeAmplifier(sample_rate_hz=FS_HZ)
    tf = q.transfer_function()
    assert isinstance(tf, control.TransferFunction)
    s = 2j * np.pi * FREQS_HZ
    np.testing.assert_allclose(np.array([tf(si) for si in s]), eq2(s), rtol=1e-9)
    np.testing.assert_allclose(q.frequency_response(FREQS_HZ), eq2(s), rtol=1e-12)
    # The high-pass of eq. 2 is visible: at 0.1 Hz the gain is ~9 % of C_s, at 100 Hz ~C_s.
    assert abs(eq2(s[0])) / C_S == pytest.approx(0.0937, rel=1e-2)
    assert abs(eq2(s[-1])) / C_S == pytest.approx(1.0, abs=2e-3)


def test_classic_simulated_sine_matches_eq2():
    q = ChargeAmplifier(sample_rate_hz=FS_HZ)
    for f in FREQS_HZ:
        q.reset()
        h = sine_response(q, f, settle_s=2.0)  # 13 R_L C_L
        assert abs(h) == pytest.approx(abs(eq2(2j * np.pi * f)), rel=1e-3)
        # ZOH: the continuous phase minus half a sample.
        assert np.angle(h / eq2(2j * np.pi * f)) == pytest.approx(-np.pi * f / FS_HZ, abs=1e-3)


def test_classic_step_decays_with_rl_cl():
    q = ChargeAmplifier(sample_rate_hz=FS_HZ)
    y, stats = q.process(np.ones(int(FS_HZ)))
    assert not stats.any_limited
    t = np.arange(len(y)) / FS_HZ
    assert y[int(0.002 * FS_HZ)] == pytest.approx(C_S * math.exp(-0.002 / (R_L * C_L)), rel=1e-2)
    sel = (t > 0.01) & (t < 0.6)
    slope, _ = np.polyfit(t[sel], np.log(y[sel]), 1)
    assert -1 / slope == pytest.approx(R_L * C_L, rel=0.02)
    assert abs(y[-1]) < C_S * 1e-2  # drifted away: eq. 2 has no DC gain


# ------------------------------------------------------------------------ eqs. 3-5
@pytest.mark.parametrize("m", [0.0, 0.1, -0.2])
def test_dc_accurate_transfer_function_is_eq4(m):
    q = DCAccurateChargeAmplifier(time_constant_mismatch=m, sample_rate_hz=FS_HZ)
    s = 2j * np.pi * FREQS_HZ
    tf = q.transfer_function()
    np.testing.assert_allclose(np.array([tf(si) for si in s]), eq4(s, m), rtol=1e-9)
    np.testing.assert_allclose(q.frequency_response(FREQS_HZ), eq4(s, m), rtol=1e-12)
    assert q.sense_resistance_ohm * C_S == pytest.approx(R_L * C_L * (1 + m), rel=1e-14)


def test_dc_accurate_matched_is_flat_cs_eq5():
    q = DCAccurateChargeAmplifier(sample_rate_hz=FS_HZ)
    assert q.dc_gain() == pytest.approx(C_S, rel=1e-14)
    h = sine_response(q, 0.1, settle_s=0.01)
    assert abs(h) == pytest.approx(C_S, rel=1e-3)
    for f in FREQS_HZ[1:]:
        q.reset()
        h = sine_response(q, f, settle_s=0.01)
        assert abs(h) == pytest.approx(abs(eq4(2j * np.pi * f, 0.0)), rel=1e-3)
    # DC step: flat C_s, no drift (contrast with the classic amplifier).
    q.reset()
    y, _ = q.process(np.ones(int(FS_HZ)))
    assert y[-1] == pytest.approx(C_S, rel=1e-9)


def test_dc_accurate_mismatch_low_frequency_gain():
    m = 0.1
    q = DCAccurateChargeAmplifier(time_constant_mismatch=m, sample_rate_hz=FS_HZ)
    documented = C_S * (R_L * C_L) / (C_S * q.sense_resistance_ohm)
    assert q.low_frequency_gain_c_per_v == pytest.approx(documented, rel=1e-14)
    assert documented == pytest.approx(C_S / (1 + m), rel=1e-14)
    assert q.dc_gain() == pytest.approx(documented, rel=1e-12)
    # Simulated: a long DC step settles at C_s/(1+m), about 9.1 % low.
    y, _ = q.process(np.ones(int(3 * FS_HZ)))  # 20 R_L C_L
    assert y[-1] == pytest.approx(documented, rel=1e-3)
    assert y[-1] / C_S == pytest.approx(0.90909, rel=1e-3)
    # Sines follow eq. 4 with the mismatch, including the ~1 Hz gain transition.
    for f in FREQS_HZ:
        q.reset()
        h = sine_response(q, f, settle_s=2.0)
        assert abs(h) == pytest.approx(abs(eq4(2j * np.pi * f, m)), rel=1e-3)


# ------------------------------------------------------------------------ streaming
def _nasty_input(rng, n):
    x = rng.normal(0, 3, n)
    x[rng.integers(0, n, 30)] = np.nan
    x[500:540] = np.nan                      # a NaN burst
    x[1000:1010] = np.inf
    x[2000:2100] = 1e300 * (-1.0) ** np.arange(100)
    x[3000:3400] = 40.0                      # beyond the rails (and the charge limit)
    return x


@pytest.mark.parametrize("mode", DRIVE_MODES)
def test_streamed_equals_one_shot(mode):
    rng = np.random.default_rng(7)
    x = _nasty_input(rng, 6000)
    # 1 MHz: 6.7 V (0.1 uC) per sample; an input bound far above the default 100 V, so that the
    # +-1e300 burst drives the linear part hard enough for the slew limit to act.
    one = make_amplifier(mode, sample_rate_hz=1e6, input_limit_v=1e6)
    y_one, st_one = one.process(x)
    stream = make_amplifier(mode, sample_rate_hz=1e6, input_limit_v=1e6)
    cuts = np.sort(rng.choice(np.arange(1, len(x)), 40, replace=False))
    parts = [stream.process(b) for b in np.split(x, cuts)]
    y_stream = np.concatenate([p[0] for p in parts])
    total = sum((p[1] for p in parts), BlockStats())
    assert np.array_equal(y_one, y_stream)
    assert total == st_one
    assert st_one.voltage_clipped > 0 and st_one.current_clipped > 0
    assert st_one.nonfinite_replaced == np.count_nonzero(~np.isfinite(x))
    assert st_one.input_clipped == 100
    assert np.all(np.isfinite(y_one))


@pytest.mark.parametrize("mode", DRIVE_MODES)
def test_nonfinite_input_held_at_last_finite(mode):
    x = np.sin(np.arange(300) / 20.0)
    bad = x.copy()
    bad[[0, 1]] = np.nan          # before any finite input: 0
    bad[100:130] = np.nan
    bad[200] = -np.inf
    held = x.copy()
    held[[0, 1]] = 0.0
    held[100:130] = x[99]
    held[200] = x[199]
    a, b = make_amplifier(mode, sample_rate_hz=FS_HZ), make_amplifier(mode, sample_rate_hz=FS_HZ)
    ya, sa = a.process(bad)
    yb, _ = b.process(held)
    assert np.array_equal(ya, yb) and sa.nonfinite_replaced == 33
    # Across a block boundary the hold continues from the previous block.
    a.reset()
    ya1, _ = a.process(bad[:110])
    ya2, _ = a.process(bad[110:])
    assert np.array_equal(np.concatenate([ya1, ya2]), yb)


def test_limit_counts_and_values():
    rails_200 = AmplifierLimits(output_voltage_limit_v=200.0)
    v = VoltageAmplifier(limits=rails_200, sample_rate_hz=FS_HZ)
    y, st = v.process(np.full(2000, 15.0))  # 300 V demanded
    assert np.max(np.abs(y)) == 200.0 and y[-1] == 200.0
    linear = scipy.signal.sosfilt(v.sos, np.full(2000, 15.0))
    assert st.voltage_clipped == np.count_nonzero(np.abs(linear) > 200.0) > 1900
    np.testing.assert_array_equal(y, np.clip(linear, -200.0, 200.0))
    assert st.current_clipped == 0  # 133 V/sample at 10 kHz is not reached by a 20 V/V, 1.5 kHz amplifier
    # A within-rails step never reaches I_lim (peak dv/dt ~1.3 V/us through the 1.5/4.9 kHz
    # poles); a 1e4 V overdrive does: clamped target 200 V, reached at 6.7 V/us.
    fast = VoltageAmplifier(limits=rails_200, sample_rate_hz=1e6, input_limit_v=1e4)
    y, st = fast.process(np.full(100, 9.0))
    assert st == BlockStats(n_samples=100)
    fast.reset()
    y, st = fast.process(np.full(100, 1e4))
    step = fast.slew_limit_per_sample
    assert y[0] == 0.0  # the ZOH model's one-sample delay
    np.testing.assert_allclose(y[1:30], step * np.arange(1, 30), rtol=1e-12)
    assert y[30] == pytest.approx(200.0, rel=1e-12) and np.all(y[32:] == 200.0)
    assert st.current_clipped in (30, 31) and st.voltage_clipped == np.count_nonzero(
        scipy.signal.sosfilt(fast.sos, np.full(100, 1e4)) > 200.0)  # 31: an ulp short of 200 after 30 steps
    assert np.max(np.abs(np.diff(np.concatenate([[0.0], y])))) <= fast.slew_limit_per_sample * (1 + 1e-12)


def test_input_beyond_the_plausible_range_is_clamped_and_counted():
    # Default input_limit_v = 100 V: one block of 1e300 cannot drive the filter state to overflow, and the
    # next sane block is amplified as if the absurd one had been 100 V.
    amp = VoltageAmplifier(sample_rate_hz=FS_HZ)
    assert amp.input_limit_v == 100.0
    y, st = amp.process(np.full(50, 1e300))
    assert st.input_clipped == 50 and np.all(np.isfinite(y)) and np.max(np.abs(y)) == amp.output_limit
    ref = VoltageAmplifier(sample_rate_hz=FS_HZ)
    ref.process(np.full(50, 100.0))
    after, ref_after = amp.process(np.full(400, 1.0))[0], ref.process(np.full(400, 1.0))[0]
    np.testing.assert_array_equal(after, ref_after)
    assert after[-1] == pytest.approx(20.0, rel=1e-3)   # back at 20 V/V x 1 V


# ------------------------------------------------------------------------ ramp to zero
@pytest.mark.parametrize("mode", DRIVE_MODES)
def test_ramp_to_zero_is_a_raised_cosine_from_the_last_output(mode):
    amp = make_amplifier(mode, sample_rate_hz=1e6)
    amp.process(np.full(3000, 4.0))
    y0 = amp.last_output
    assert y0 != 0
    n = 2000  # 2 ms; the slew limit alone would allow about 20 samples
    ramp = amp.ramp_to_zero(n)
    k = np.arange(1, n + 1)
    np.testing.assert_allclose(ramp, y0 * (1 + np.cos(np.pi * k / n)) / 2, rtol=1e-12, atol=1e-15 * abs(y0))
    assert len(ramp) == n and ramp[-1] == 0.0 and amp.last_output == 0.0
    steps = np.diff(np.concatenate([[y0], ramp, [0.0]]))
    # Smooth: no sample moves more than pi/2 |y0| / n, and the slope starts and ends at ~0 (the
    # first and last steps are about pi / (2 n) of the largest, here 1/1000 of it).
    assert np.max(np.abs(steps)) <= np.pi / 2 * abs(y0) / n * (1 + 1e-9)
    assert abs(steps[0]) < 1e-3 * np.max(np.abs(steps)) and abs(steps[-2]) < 1e-3 * np.max(np.abs(steps))
    # After the ramp the amplifier is at rest: zero input gives zero output.
    y, _ = amp.process(np.zeros(100))
    assert np.array_equal(y, np.zeros(100))
    assert len(amp.ramp_to_zero(10)) == 0


def test_ramp_to_zero_lengthened_by_the_slew_limit_and_in_pieces():
    amp = VoltageAmplifier(sample_rate_hz=1e6)
    amp.process(np.full(3000, 5.0))
    y0 = amp.last_output  # 100 V at 6.67 V/sample: a raised cosine needs >= 24 samples
    step = amp.slew_limit_per_sample
    fast = amp.ramp_to_zero(1)
    n = math.ceil(np.pi / (2 * math.asin(step / y0)))
    assert len(fast) == n == 24 and fast[-1] == 0.0
    steps = np.abs(np.diff(np.concatenate([[y0], fast])))
    assert steps.max() <= step and steps.max() > 0.95 * step  # as fast as the slew limit allows, no faster
    amp.reset()
    amp.process(np.full(3000, 5.0))
    whole = amp.ramp_to_zero(1000)
    amp.reset()
    amp.process(np.full(3000, 5.0))
    pieces = [amp.ramp_to_zero(1000, n_max=300) for _ in range(4)]
    assert [len(p) for p in pieces] == [300, 300, 300, 100] and amp.last_output == 0.0
    np.testing.assert_array_equal(np.concatenate(pieces), whole)  # one cosine, continued
    # A block processed in between ends the old plan: the next ramp starts from the new output.
    amp.reset()
    amp.process(np.full(3000, 5.0))
    amp.ramp_to_zero(1000, n_max=300)
    amp.process(np.full(10, 0.0))
    again = amp.ramp_to_zero(1000)
    assert len(again) == 1000 and again[-1] == 0.0


@pytest.mark.parametrize("n", [0, 1, 2, 257])
def test_steps_are_diff_with_the_previous_sample_bit_for_bit(n):
    from piezo_model.amplifiers import _steps

    x = np.random.default_rng(n).standard_normal(n) * 1e3
    got = _steps(x, 0.3)
    assert got.dtype == np.float64 and np.array_equal(got, np.diff(x, prepend=0.3))
