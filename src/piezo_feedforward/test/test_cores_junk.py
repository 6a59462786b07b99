"""Whatever junk comes first, the feedforward and the generator's flow control handle the valid stream right."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from piezo_feedforward.feedforward import FeedforwardCore
from piezo_feedforward.generator import GeneratorCore
from piezo_model.parameters import defaults

FS = 63000.0
B = 1024

junk_block = st.tuples(
    st.one_of(st.integers(0, 10**6), st.integers(2**62, 2**62 + 10**6), st.integers(2**63 - 5000, 2**64 + 10),
              st.integers(-10, -1)),
    st.integers(0, 3000),
    st.sampled_from([0.0, 1.0, 1e300, -1e300, float("nan"), float("inf")]),
    st.sampled_from([("position", "um"), ("position", "um"), ("voltage", "V")]),
)


@settings(max_examples=25, deadline=None)
@given(st.lists(junk_block, max_size=10), st.sampled_from(["dc_gain", "optimal_inverse"]))
def test_valid_desired_after_junk_gives_the_fresh_feedforward(junk, mode):
    params = {**defaults("feedforward"), "mode": mode}
    core, fresh = FeedforwardCore(params), FeedforwardCore(params)
    for first, n, value, (q, u) in junk:
        core.push_desired(first, np.full(n, value), FS, q, u)
    gen = GeneratorCore({**defaults("trajectory_generator"), "frequency_hz": 75.0}, 3 * 2**61)
    blocks = [gen.next_block() for _ in range(40)]
    out, ref = [], []
    for first, y in blocks:
        out += core.push_desired(first, y, FS)[0]
        ref += fresh.push_desired(first, y, FS)[0]
    # The valid stream restarts the filter (a gap or a restart): from then on it is the fresh one's.
    assert [f for f, _ in out] == [f for f, _ in ref] and len(out) >= 30
    for (_, a), (_, b) in zip(out, ref):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(-(10**9), 10**18), st.integers(0, 10**6)), max_size=20))
def test_flow_control_stays_bounded_whatever_measured_indices_come(junk):
    ahead = 16
    gen = GeneratorCore({**defaults("trajectory_generator"), "max_blocks_ahead": ahead}, 0)
    for _ in range(ahead):
        gen.next_block()
    for first, n in junk:
        gen.on_measured(max(0, first), n)
        assert 0 <= gen.due_batch() <= ahead
    # Valid credits after the junk: one more block each, never more.
    sent = gen.next_sample
    done = max(gen.measured_end or 0, 0)
    for k in range(done // B, sent // B):
        gen.on_measured(k * B, B)
    assert gen.due_batch() == ahead - (gen.next_sample - (gen.measured_end or 0)) // B
    assert gen.due_batch() <= ahead
