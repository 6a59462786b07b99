"""BlockFilter: blocks of any size give the one-shot sosfilt result bit for bit."""

import numpy as np
import pytest
import scipy.signal
from hypothesis import given, settings
from hypothesis import strategies as st
from piezo_waveform.filters import BlockFilter

SOS = scipy.signal.butter(4, 0.1, output="sos")


@settings(max_examples=40, deadline=None)
@given(st.lists(st.integers(1, 700), min_size=1, max_size=12), st.floats(-5, 5))
def test_blocks_equal_one_call_bit_for_bit(sizes, start):
    x = np.random.default_rng(len(sizes)).standard_normal(sum(sizes)) + start
    f = BlockFilter(SOS, initial_input=start)
    edges = np.cumsum([0, *sizes])
    streamed = np.concatenate([f.process(x[a:b]) for a, b in zip(edges[:-1], edges[1:])])
    one, _ = scipy.signal.sosfilt(SOS, x, zi=scipy.signal.sosfilt_zi(SOS) * start)
    assert np.array_equal(streamed, one)


def test_starts_at_rest_for_its_initial_input():
    f = BlockFilter(SOS, initial_input=2.5)
    y = f.process(np.full(100, 2.5))
    assert np.max(np.abs(y - 2.5 * f.dc_gain())) < 1e-12


def test_dc_gain_and_reset():
    f = BlockFilter(SOS)
    assert f.dc_gain() == pytest.approx(1.0, rel=1e-12)
    first = f.process(np.ones(50))
    f.reset()
    assert np.array_equal(f.process(np.ones(50)), first)


def test_unstable_filter_starts_from_zero_state():
    f = BlockFilter([[1.0, 0, 0, 1.0, -1.5, 0.0]])  # pole at z = 1.5
    assert np.array_equal(f.zi, np.zeros((1, 2)))


def test_bad_shape_refused():
    with pytest.raises(ValueError, match=r"shape \(n_sections, 6\)"):
        BlockFilter([[1.0, 2.0, 3.0]])


@settings(max_examples=25, deadline=None)
@given(st.lists(st.integers(1, 500), min_size=1, max_size=8), st.floats(-5, 5))
def test_kernel_path_and_sosfilt_path_agree_bit_for_bit(sizes, start):
    # Every block through scipy's kernel directly (where available) and through sosfilt itself:
    # the same outputs and the same carried state, block by block.
    x = np.random.default_rng(sum(sizes)).standard_normal(sum(sizes)) * 3.0 + start
    fast, public = BlockFilter(SOS, initial_input=start), BlockFilter(SOS, initial_input=start)
    public._kernel = None
    edges = np.cumsum([0, *sizes])
    for a, b in zip(edges[:-1], edges[1:]):
        assert np.array_equal(fast.process(x[a:b]), public.process(x[a:b]))
        assert np.array_equal(fast.zi, public.zi) and fast.zi.shape == public.zi.shape == (len(SOS), 2)


def test_kernel_path_leaves_the_callers_block_alone():
    f = BlockFilter(SOS)
    block = np.linspace(-1.0, 1.0, 64)
    kept = block.copy()
    y = f.process(block)
    assert np.array_equal(block, kept) and not np.shares_memory(y, block)
    ints = f.process(np.arange(5))   # integers are filtered as floats, as sosfilt does
    assert ints.dtype == np.float64
