"""AmplifierCore: what the amplifier node streams, without ROS.

The limits hold whatever the input (NaN, Inf, 1e300, any block sizes); an absurd block does not
poison the state; the stop ramp is a raised cosine over ``stop_ramp_s`` that ends exactly at 0 within
the slew limit.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from piezo_charge_amp.core import AmplifierCore
from piezo_model.parameters import defaults

FS = 63000.0
SLEW_V_PER_SAMPLE = 0.1 / 15e-9 / FS      # I_lim / C_L per sample (defaults)


def core(mode="voltage", **kw):
    events = []
    params = {**defaults("amplifier"), "drive_mode": mode, **kw}
    return AmplifierCore(params, lambda *e: events.append(e)), events


def stream(c, blocks, first=0):
    out = []
    for b in blocks:
        got = c.process(first, b, FS)
        first += len(b)
        if got is not None:
            out.append(got[1])
    return np.concatenate(out) if out else np.zeros(0)


samples = st.one_of(st.floats(-1e300, 1e300), st.just(float("nan")), st.just(float("inf")), st.floats(-20, 20))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.lists(samples, min_size=1, max_size=300), min_size=1, max_size=8),
       st.sampled_from(["voltage", "charge", "charge_dc_accurate"]))
def test_limits_hold_for_any_input(blocks, mode):
    c, _ = core(mode)
    out = stream(c, [np.array(b) for b in blocks])
    assert np.all(np.isfinite(out))
    scale = 1.0 if mode == "voltage" else 15e-9   # charge modes: q = C_L v
    assert np.max(np.abs(out)) <= 300.0 * scale * (1 + 1e-12)
    steps = np.abs(np.diff(np.concatenate([[0.0], out])))
    assert steps.max() <= SLEW_V_PER_SAMPLE * scale * (1 + 1e-9)


def test_absurd_block_does_not_poison_the_state():
    # A clean stream, the same with one 1e300 block in the middle: 0.2 s after it the two agree
    # to within 1e-9 of full scale (the input clamp kept the filter state finite and bounded).
    rng = np.random.default_rng(0)
    u = np.sin(2 * np.pi * 50 * np.arange(40 * 1024) / FS) * 5 + 0.01 * rng.standard_normal(40 * 1024)
    blocks = np.split(u, 40)
    clean, _ = core()
    ref = stream(clean, blocks)
    bad, events = core()
    poisoned = list(blocks)
    poisoned[10] = np.full(1024, 1e300)
    got = stream(bad, poisoned)
    assert np.all(np.isfinite(got))
    after = slice(23 * 1024, 40 * 1024)
    assert np.max(np.abs(got[after] - ref[after])) < 1e-9 * 300
    assert ("input_clipped", "1024 samples in block 10240 (1024 so far)", 1, 1024) in events


def test_block_stream_equals_one_block():
    u = 5 * np.sin(2 * np.pi * 75 * np.arange(8192) / FS)
    a, _ = core("charge_dc_accurate")
    b, _ = core("charge_dc_accurate")
    assert np.array_equal(stream(a, [u]), stream(b, np.split(u, [100, 1000, 1001, 5000])))


@pytest.mark.parametrize("mode", ["voltage", "charge_dc_accurate"])
def test_ramp_to_zero_ends_at_zero_within_slew_and_follows_the_stream(mode):
    c, events = core(mode)
    u = np.full(2048, 10.0)  # 200 V / 200 V-equivalent
    out = stream(c, [u[:1024], u[1024:]])
    blocks = c.ramp_to_zero()
    assert blocks and blocks[0][0] == 2048
    firsts = [f for f, _ in blocks]
    assert firsts == list(np.cumsum([2048] + [len(b) for _, b in blocks[:-1]]))
    ramp = np.concatenate([b for _, b in blocks])
    assert ramp[-1] == 0.0
    scale = 1.0 if mode == "voltage" else 15e-9
    steps = np.abs(np.diff(np.concatenate([[out[-1]], ramp])))
    assert steps.max() <= SLEW_V_PER_SAMPLE * scale * (1 + 1e-9)
    # The stream is forgotten: the next block starts a new one. Remembered, a block at sample 0
    # would lie behind the end of the ramp (a refused duplicate, reported).
    n_events = len(events)
    got = c.process(0, np.zeros(16), FS)
    assert got is not None, events[n_events:]
    assert got[0] == 0 and len(got[1]) == 16
    assert events[n_events:] == []


@pytest.mark.parametrize("mode", ["voltage", "charge_dc_accurate"])
def test_the_stop_ramp_is_a_raised_cosine_over_stop_ramp_s_from_the_last_sample_sent(mode):
    """From 200 V the slew limit (106 V per sample) would allow 2 samples: the stop takes 50 ms."""
    c, _ = core(mode)
    out = stream(c, [np.full(4096, 10.0)])
    y0 = out[-1]
    ramp = np.concatenate([b for _, b in c.ramp_to_zero()])
    n = round(0.05 * FS)
    assert len(ramp) == n == 3150 and ramp[-1] == 0.0
    k = np.arange(1, n + 1)
    np.testing.assert_allclose(ramp, y0 * (1 + np.cos(np.pi * k / n)) / 2, rtol=1e-12, atol=1e-15 * abs(y0))
    steps = np.abs(np.diff(np.concatenate([[y0], ramp])))
    # 200 V * sin(pi / 6300) = 0.0997 V per sample at most (charge: 300 V-equivalent, 0.15 V), where a
    # ramp at the slew limit steps by 100 V.
    assert steps.max() <= abs(y0) * np.sin(np.pi / (2 * n)) * (1 + 1e-9)
    assert steps.max() < 2e-3 * SLEW_V_PER_SAMPLE * (1.0 if mode == "voltage" else 15e-9)


def test_the_stop_ramp_follows_stop_ramp_s_and_is_lengthened_only_by_the_slew_limit():
    c, _ = core(stop_ramp_s=0.2)
    stream(c, [np.full(2048, 10.0)])
    assert sum(len(b) for _, b in c.ramp_to_zero()) == round(0.2 * FS)
    # 1 mA into 15 nF: 1.06 V per sample; a raised cosine from 200 V needs >= 297 samples.
    c, _ = core(stop_ramp_s=0.0, output_current_limit_a=1e-3)
    out = stream(c, [np.full(63000, 10.0)])
    y0 = out[-1]
    ramp = np.concatenate([b for _, b in c.ramp_to_zero()])
    step = 1e-3 / 15e-9 / FS
    assert len(ramp) == np.ceil(np.pi / (2 * np.arcsin(step / abs(y0)))) and ramp[-1] == 0.0
    assert np.abs(np.diff(np.concatenate([[y0], ramp]))).max() <= step


def test_ramp_of_an_idle_amplifier_is_empty():
    c, _ = core()
    assert c.ramp_to_zero() == []


def test_refused_blocks_are_reported_and_change_nothing():
    c, events = core()
    assert c.process(0, np.ones(16), 48000.0) is None
    assert events[-1][0] == "bad_rate" and events[-1][2] == 2
    assert c.process(0, np.ones(16), FS, "position", "um") is None
    assert events[-1][0] == "bad_kind"
    assert c.intake.expected is None
