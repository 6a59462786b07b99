"""Whatever junk comes first, the simulator and its DAQ FIFO process the valid stream after it right."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from piezo_model.parameters import defaults
from piezo_plant_sim.core import DaqFifo, TubeSimCore

FS = 63000.0
B = 512

junk_block = st.tuples(
    st.one_of(st.integers(0, 10**6), st.integers(2**62, 2**62 + 10**6), st.integers(2**63 - 5000, 2**64 + 10),
              st.integers(-10, -1)),
    st.integers(0, 3000),
    st.sampled_from([0.0, 50.0, 1e300, -1e300, float("nan"), float("inf")]),
    st.sampled_from([("voltage", "V"), ("voltage", "V"), ("charge", "C"), ("position", "um")]),
)


@settings(max_examples=30, deadline=None)
@given(st.lists(junk_block, max_size=10))
def test_valid_drive_after_junk_is_simulated_correctly(junk):
    params = {**defaults("tube_sim"), "hysteresis_enabled": False, "sensor_noise_rms": 0.0, "adc_bits": 0}
    core, fresh = TubeSimCore(params), TubeSimCore(params)
    for first, n, value, (q, u) in junk:
        acc = core.accept(first, np.full(n, value), FS, q, u)
        if acc is not None:
            core.simulate(acc.samples)
    if core.quantity not in (None, "voltage"):
        return   # the junk fixed the stream to charge: voltage is refused, as documented (bad_kind)
    start = 3 * 2**61   # 2^61 from any junk index: the sequencer sees a gap or a restart
    x = 100.0 * np.sin(2 * np.pi * 25 * np.arange(120 * B) / FS)
    ys, ys_ref = [], []
    for k in range(120):
        acc = core.accept(start + k * B, x[k * B:(k + 1) * B], FS, "voltage", "V")
        assert acc is not None and acc.first_sample == start + k * B
        ys.append(core.simulate(acc.samples))
        ref = fresh.accept(start + k * B, x[k * B:(k + 1) * B], FS, "voltage", "V")
        ys_ref.append(fresh.simulate(ref.samples))
    y, y_ref = np.concatenate(ys), np.concatenate(ys_ref)
    assert np.all(np.isfinite(y))
    # The tube's lightest mode rings out within a second at most from the clamped +-1000 V.
    tail = slice(-10 * B, None)
    np.testing.assert_allclose(y[tail], y_ref[tail], rtol=0, atol=1e-3)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.integers(-5, 10**7), st.integers(1, 4000)), max_size=15))
def test_fifo_plays_a_restarted_stream_after_any_junk(junk):
    fifo = DaqFifo(FS, B, 4 * B, 64 * B)
    now = 0.0
    for first, n in junk:
        fifo.push(max(0, first), np.ones(n), now)
        now += 0.001
        fifo.due(now)
    fifo.restart()   # what tube_sim does when its sequencer calls the stream restarted
    start = 2**62
    played = []
    for k in range(40):
        fifo.push(start + k * B, np.full(B, float(k)), now)
        now += B / FS
        for tr in fifo.due(now):
            played += [(a, d) for a, d in tr.pieces]
    firsts = [a for a, _ in played]
    assert firsts == [start + k * B for k in range(len(firsts))] and len(firsts) >= 30
    assert all(np.all(d == k) for k, (_, d) in enumerate(played))
