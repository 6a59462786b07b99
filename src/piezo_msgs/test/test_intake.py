"""BlockIntake: sequence check -> report -> trim -> hold -> clamp."""

import numpy as np
from piezo_waveform.intake import ERROR, WARN, BlockIntake
from piezo_waveform.sequencer import BlockSequencer

FS = 63000.0


def make(**kw):
    events = []
    intake = BlockIntake(BlockSequencer(FS, max_block_samples=4096), lambda *e: events.append(e), **kw)
    return intake, events


def test_clean_stream_reports_nothing():
    intake, events = make(stream="drive")
    for k in range(3):
        got = intake.accept(k * 16, np.ones(16), FS)
        assert got.first_sample == k * 16 and got.samples.tolist() == [1.0] * 16
    assert events == []


def test_gap_is_warned_with_its_range_and_data_is_used():
    intake, events = make(stream="drive")
    intake.accept(0, np.ones(16), FS)
    got = intake.accept(48, np.ones(16), FS)
    assert got is not None and got.first_sample == 48
    assert events == [("drive_missing_samples", "32 samples before block 48 never arrived (32 so far)", WARN, 32),
                      ("drive_gap", "samples 16..47 never arrived (32 samples)", WARN, 1)]


def test_refused_block_is_an_error_and_returns_none():
    intake, events = make()
    intake.accept(0, np.ones(16), FS)
    assert intake.accept(0, np.ones(16), FS) is None
    assert events[0][0] == "duplicate" and events[0][2] == ERROR
    assert intake.expected == 16


def test_overlap_trims_head():
    intake, _ = make()
    intake.accept(0, np.arange(16.0), FS)
    got = intake.accept(8, np.arange(16.0), FS)
    assert got.first_sample == 16 and got.samples.tolist() == list(np.arange(8.0, 16.0))


def test_nonfinite_held_and_counted():
    intake, events = make(stream="u")
    intake.accept(0, np.array([1.0, 2.0]), FS)
    got = intake.accept(2, np.array([np.nan, np.inf, 3.0]), FS)
    assert got.samples.tolist() == [2.0, 2.0, 3.0] and got.nonfinite == 2
    assert events[-1][0] == "u_nonfinite" and events[-1][2] == ERROR and events[-1][3] == 2
    assert intake.nonfinite_total == 2


def test_absurd_finite_values_are_clamped_to_the_plausible_range():
    intake, events = make(limit=100.0)
    got = intake.accept(0, np.array([1e300, -1e300, 5.0]), FS)
    assert got.samples.tolist() == [100.0, -100.0, 5.0] and got.clamped == 2
    assert events[-1][0] == "clamped" and events[-1][3] == 2


def test_nonfinite_pass_when_not_held():
    intake, events = make(hold_nonfinite=False)
    got = intake.accept(0, np.array([np.nan, 1.0]), FS)
    assert np.isnan(got.samples[0]) and events == []


def test_held_and_clamped_together_with_a_clean_block_between():
    # Hold and clamp both on (the feedforward's intake): a clean block is passed as it is and
    # still sets the value a later non-finite head is held at.
    intake, events = make(limit=100.0)
    clean = intake.accept(0, np.array([1.0, -7.5]), FS)
    assert clean.samples.tolist() == [1.0, -7.5] and (clean.nonfinite, clean.clamped) == (0, 0)
    assert intake.last_finite == -7.5 and events == []
    got = intake.accept(2, np.array([np.nan, 250.0, np.inf, 100.0]), FS)
    assert got.samples.tolist() == [-7.5, 100.0, 100.0, 100.0] and (got.nonfinite, got.clamped) == (2, 2)
    assert [e[0] for e in events] == ["nonfinite", "clamped"]


def test_an_infinite_limit_still_holds_infinity():
    intake, events = make(limit=float("inf"))
    intake.accept(0, np.array([3.0]), FS)
    got = intake.accept(1, np.array([np.inf, -np.inf, 4.0]), FS)
    assert got.samples.tolist() == [3.0, 3.0, 4.0] and got.nonfinite == 2
    assert events[-1][0] == "nonfinite"
