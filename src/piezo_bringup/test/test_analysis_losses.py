"""A run that lost samples: every analysis says how many and where, instead of failing inside numpy."""

from __future__ import annotations

import numpy as np
import pytest
from piezo_bringup.analysis import LostSamples, complete_windows, missing_ranges, window
from piezo_bringup.bagio import WaveformSeries

from piezo_bringup import analysis

FS = 63000.0
BLOCK = 1024


def _series(n_blocks: int, lost_blocks=(), value=lambda k: np.sin(2 * np.pi * 10 * k / FS)) -> WaveformSeries:
    """A series as load_waveforms gives it, with the blocks of ``lost_blocks`` never recorded."""
    k = np.arange(n_blocks * BLOCK)
    samples = value(k).astype(float)
    kept = [b for b in range(n_blocks) if b not in lost_blocks]
    last = (kept[-1] + 1) * BLOCK
    gaps = []
    for b in sorted(lost_blocks):
        if b * BLOCK < last:
            samples[b * BLOCK:(b + 1) * BLOCK] = np.nan
            if gaps and gaps[-1][0] + gaps[-1][1] == b * BLOCK:
                gaps[-1] = (gaps[-1][0], gaps[-1][1] + BLOCK)
            else:
                gaps.append((b * BLOCK, BLOCK))
    first = kept[0] * BLOCK
    gaps = [(a, n) for a, n in gaps if a >= first]
    return WaveformSeries(first, samples[first:last], FS, "position", "um", len(kept), gaps)


def test_missing_ranges_cover_a_late_start_the_gaps_and_an_early_end():
    s = _series(20, lost_blocks=(0, 5, 6, 19))
    assert missing_ranges(s, 0, 20 * BLOCK) == [(0, BLOCK), (5 * BLOCK, 2 * BLOCK), (19 * BLOCK, BLOCK)]
    assert missing_ranges(s, 8 * BLOCK, 18 * BLOCK) == []
    w = window(s, 18 * BLOCK, 21 * BLOCK)
    assert len(w) == 3 * BLOCK and np.isfinite(w[:BLOCK]).all() and np.isnan(w[BLOCK:]).all()


def test_complete_windows_name_the_topic_the_count_and_where():
    full, lossy = _series(40), _series(40, lost_blocks=(10, 11, 12, 39))
    got = complete_windows({"desired_position": full, "measured_position": full}, 2048, 30 * BLOCK)
    assert {k: len(v) for k, v in got.items()} == {"desired_position": 30 * BLOCK - 2048,
                                                   "measured_position": 30 * BLOCK - 2048}
    with pytest.raises(LostSamples) as err:
        complete_windows({"desired_position": full, "amplifier_input": lossy}, 2048, 40 * BLOCK)
    text = str(err.value)
    assert "amplifier_input: 4096 samples (65.0 ms) missing at 10240..13312 (3072 samples), 39936..40960 " \
           "(1024 samples)" in text, text
    assert "window 2048..40960" in text and "desired_position" not in text


@pytest.mark.parametrize("lost", [(20,), (21, 22), tuple(range(40, 50)), (47,)])
def test_analyse_bag_refuses_a_run_with_dropped_blocks(monkeypatch, lost):
    # 10 Hz: 6300-sample periods; 2 discarded + 5 measured = 44100 samples, blocks 0..43.
    n = 50
    desired = _series(n)
    runs = {"/piezo/desired_position": desired, "/piezo/amplifier_input": _series(n),
            "/piezo/measured_position": _series(n, lost_blocks=lost)}
    monkeypatch.setattr(analysis, "load_waveforms", lambda bag: runs)
    if lost[0] * BLOCK >= 7 * 6300:   # outside the analysed window: no loss to report
        assert analysis.analyse_bag("bag", 10.0, 2, 5)["samples_compared"] == 5 * 6300
        return
    in_window = min(len(lost) * BLOCK, 7 * 6300 - lost[0] * BLOCK)
    with pytest.raises(LostSamples, match=rf"measured_position: {in_window} samples .* missing at "
                                          rf"{lost[0] * BLOCK}\.\."):
        analysis.analyse_bag("bag", 10.0, 2, 5)
