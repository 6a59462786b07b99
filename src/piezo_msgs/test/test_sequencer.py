"""BlockSequencer: every verdict kind, with the sample indices it reports."""

import pytest
from hypothesis import given
from hypothesis import strategies as st
from piezo_waveform.sequencer import MAX_SAMPLE_INDEX, BlockSequencer

FS = 63000.0


def seq(**kw):
    return BlockSequencer(FS, {"position": {"um"}}, max_block_samples=4096, resync_samples=10000, **kw)


def test_contiguous_stream_is_ok_after_first():
    s = seq()
    kinds = [s.check(k * 1024, 1024, FS, "position", "um").kind for k in range(5)]
    assert kinds == ["first", "ok", "ok", "ok", "ok"]
    assert s.expected == 5 * 1024 and s.samples_missing == 0


def test_gap_reports_the_missing_range_and_is_accepted():
    s = seq()
    s.check(0, 1024, FS, "position", "um")
    v = s.check(3072, 1024, FS, "position", "um")
    assert (v.accept, v.kind, v.missing) == (True, "gap", 2048)
    assert "samples 1024..3071 never arrived (2048 samples)" == v.detail
    assert s.expected == 4096 and s.samples_missing == 2048


def test_block_behind_is_duplicate_and_leaves_position():
    s = seq()
    for k in range(4):
        s.check(k * 1024, 1024, FS, "position", "um")
    v = s.check(1024, 1024, FS, "position", "um")
    assert (v.accept, v.kind) == (False, "duplicate")
    assert s.expected == 4096
    assert s.check(4096, 1024, FS, "position", "um").kind == "ok"  # nothing after it is lost


def test_far_behind_is_a_restart_and_resynchronises():
    s = seq()
    s.check(100_000, 1024, FS, "position", "um")
    v = s.check(0, 1024, FS, "position", "um")
    assert (v.accept, v.kind) == (True, "restart")
    assert s.expected == 1024


def test_overlap_drops_the_head():
    s = seq()
    s.check(0, 1024, FS, "position", "um")
    v = s.check(512, 1024, FS, "position", "um")
    assert (v.accept, v.kind, v.skip) == (True, "overlap", 512)
    assert s.expected == 1536


@pytest.mark.parametrize(("first", "n", "rate", "q", "u", "kind"), [
    (0, 0, FS, "position", "um", "empty"),
    (0, 4097, FS, "position", "um", "oversize"),
    (MAX_SAMPLE_INDEX - 10, 1024, FS, "position", "um", "index_range"),
    (-5, 1024, FS, "position", "um", "index_range"),
    (0, 1024, 48000.0, "position", "um", "bad_rate"),
    (0, 1024, float("nan"), "position", "um", "bad_rate"),
    (0, 1024, FS, "voltage", "V", "bad_kind"),
])
def test_refused_blocks_name_the_reason_and_change_nothing(first, n, rate, q, u, kind):
    s = seq()
    s.check(0, 1024, FS, "position", "um")
    v = s.check(first, n, rate, q, u)
    assert (v.accept, v.kind) == (False, kind)
    assert s.expected == 1024 and s.counts[kind] == 1


def test_last_block_below_the_index_limit_is_accepted():
    s = seq()
    v = s.check(MAX_SAMPLE_INDEX - 1024, 1024, FS, "position", "um")
    assert v.accept and s.expected == MAX_SAMPLE_INDEX


def test_reset_makes_the_next_block_first():
    s = seq()
    s.check(0, 1024, FS, "position", "um")
    s.reset()
    assert s.check(50_000, 1024, FS, "position", "um").kind == "first"


def test_rate_is_adopted_from_the_first_block_when_unset():
    s = BlockSequencer(None)
    s.check(0, 10, 1000.0)
    assert s.sample_rate == 1000.0
    assert s.check(10, 10, 2000.0).kind == "bad_rate"


@given(st.lists(st.tuples(st.integers(0, 200_000), st.integers(0, 5000)), max_size=60))
def test_expected_only_moves_to_the_end_of_an_accepted_block(blocks):
    # Whatever arrives, the position is the end of the last accepted block and refused blocks
    # never move it; missing samples are counted only for gaps.
    s = seq()
    expected, missing = None, 0
    for first, n in blocks:
        v = s.check(first, n, FS, "position", "um")
        if v.accept:
            assert v.kind in ("first", "ok", "gap", "restart", "overlap")
            assert 0 <= v.skip < n
            if v.kind == "gap":
                assert v.missing == first - expected > 0
            missing += v.missing
            expected = first + n
        else:
            assert v.kind in ("duplicate", "empty", "oversize")
        assert s.expected == expected
    assert s.samples_missing == missing
