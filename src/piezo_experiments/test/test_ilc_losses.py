"""The experiments' own analyses refuse a run that lost samples, naming the loss (the ILC analysis)."""

from __future__ import annotations

import numpy as np
import pytest
from piezo_bringup.analysis import LostSamples
from piezo_bringup.bagio import WaveformSeries
from piezo_experiments.learning import analyse_ilc_bag

from piezo_bringup import analysis

FS, P = 63000.0, 630      # 100 Hz periods


def _series(n: int, gap=None) -> WaveformSeries:
    samples = np.tile(np.sin(2 * np.pi * np.arange(P) / P), n // P)
    gaps = []
    if gap is not None:
        samples[gap[0]:gap[0] + gap[1]] = np.nan
        gaps = [gap]
    return WaveformSeries(0, samples, FS, "position", "um", len(samples) // 630, gaps)


def test_ilc_analysis_refuses_a_run_with_a_lost_block(monkeypatch):
    n = 40 * P
    runs = {"/piezo/desired_position": _series(n), "/piezo/amplifier_input": _series(n),
            "/piezo/measured_position": _series(n, gap=(5040, 1260))}
    monkeypatch.setattr(analysis, "load_waveforms", lambda bag: runs)
    with pytest.raises(LostSamples, match=r"measured_position: 1260 samples \(20.0 ms\) missing at 5040\.\.6300"):
        analyse_ilc_bag("bag", P, 0, 3)
    # The same run without the loss is analysed (one table, replayed throughout).
    runs["/piezo/measured_position"] = _series(n)
    assert analyse_ilc_bag("bag", P, 0, 3)["tables"] == 1
