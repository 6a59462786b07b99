"""hold_last_finite: NaN and Inf become the last finite sample, across blocks."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from piezo_waveform.hold import hold_last_finite


def test_holds_within_and_across_blocks():
    a, n, last = hold_last_finite([1.0, np.nan, np.inf, 4.0, -np.inf], last_finite=0.0)
    assert a.tolist() == [1.0, 1.0, 1.0, 4.0, 4.0] and n == 3 and last == 4.0
    b, n, last = hold_last_finite([np.nan, 2.0], last_finite=last)
    assert b.tolist() == [4.0, 2.0] and n == 1 and last == 2.0


def test_all_nonfinite_block_holds_the_previous_value():
    out, n, last = hold_last_finite(np.full(8, np.nan), last_finite=-3.0)
    assert out.tolist() == [-3.0] * 8 and n == 8 and last == -3.0


def test_clean_block_is_returned_unchanged():
    x = np.arange(5.0)
    out, n, last = hold_last_finite(x, 7.0)
    assert out is x and n == 0 and last == 4.0


def test_empty_and_2d():
    out, n, last = hold_last_finite([], 1.5)
    assert out.size == 0 and n == 0 and last == 1.5
    with pytest.raises(ValueError, match="one-dimensional"):
        hold_last_finite(np.zeros((2, 2)))


@given(st.lists(st.one_of(st.floats(-1e6, 1e6), st.just(float("nan")), st.just(float("inf"))), max_size=50))
def test_output_finite_and_equal_where_input_finite(values):
    x = np.array(values, float)
    out, n, _ = hold_last_finite(x, 0.5)
    assert np.all(np.isfinite(out))
    assert np.array_equal(out[np.isfinite(x)], x[np.isfinite(x)])
    assert n == np.count_nonzero(~np.isfinite(x))
