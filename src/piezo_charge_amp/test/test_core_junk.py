"""Whatever junk comes first (indices, lengths, values, rates), the valid stream after it is processed right."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from piezo_charge_amp.core import AmplifierCore
from piezo_model.parameters import defaults

FS = 63000.0
B = 256

junk_block = st.tuples(
    st.one_of(st.integers(0, 10**6), st.integers(2**62, 2**62 + 10**6), st.integers(2**63 - 5000, 2**64 + 10),
              st.integers(-10, -1)),   # first_sample
    st.integers(0, 2000),                                                                   # length
    st.sampled_from([0.0, 5.0, -300.0, 1e300, -1e300, float("nan"), float("inf")]),          # value
    st.sampled_from([FS, FS, 48000.0, 0.0]),                                                 # sample rate
)


def valid_stream(start, n):
    t = np.arange(start, start + n * B) / FS
    return [(start + k * B, 4.0 * np.sin(2 * np.pi * 75 * t[k * B:(k + 1) * B])) for k in range(n)]


@settings(max_examples=40, deadline=None)
@given(st.lists(junk_block, max_size=12), st.sampled_from(["voltage", "charge_dc_accurate"]))
def test_valid_blocks_after_junk_are_processed_correctly(junk, mode):
    params = {**defaults("amplifier"), "drive_mode": mode}
    core, fresh = AmplifierCore(params), AmplifierCore(params)
    for first, n, value, rate in junk:
        core.process(first, np.full(n, value), rate)
    # A producer that (re)starts above anything junk reached: the sequencer takes it as a gap or
    # a restart, never as a duplicate, so every valid block is accepted at its own index.
    start = 3 * 2**61   # 2^61 from any junk index: the sequencer sees a gap or a restart
    stream = valid_stream(start, 60)
    out = [core.process(f, x, FS) for f, x in stream]
    ref = [fresh.process(f, x, FS) for f, x in stream]
    assert all(o is not None and o[0] == f for o, (f, _) in zip(out, stream))
    y = np.concatenate([o[1] for o in out])
    y_ref = np.concatenate([r[1] for r in ref])
    scale = 300.0 if mode == "voltage" else 300.0 * 15e-9
    assert np.all(np.isfinite(y)) and np.max(np.abs(y)) <= scale * (1 + 1e-12)
    # Once the junk's last output has slewed away and the filter forgot it (the amplifier's poles
    # are fast; 0.1 s here), the output is the fresh amplifier's.
    tail = slice(len(y) // 2, None)
    np.testing.assert_allclose(y[tail], y_ref[tail], rtol=0, atol=1e-9 * scale)
