"""The tracking monitor on a trajectory whose period is a whole-sample repeat of several cycles.

225 Hz at 62 500 S/s: 277.78 samples per cycle, a period of 2500 samples = 9 cycles. Windows are
whole periods; the hysteresis-width fit spans 1/16 of one cycle (17 samples), as for a one-cycle
period, not 1/16 of the repeat (capped at 32).
"""

import numpy as np
import pytest
from piezo_bringup.crossings import crossing_fit_half_width
from piezo_bringup.monitor import MonitorCore
from piezo_bringup.tracking import tracking_stats
from piezo_feedforward.trajectories import FilteredTriangle
from piezo_model.parameters import defaults

FS = 62500.0
F_HZ = 225.0
BLOCK = 1000
DELAY = 6   # measured = desired 6 samples late: a lagging loop of known width


def test_fit_half_width_is_a_sixteenth_of_one_cycle():
    assert crossing_fit_half_width(2500, 9) == 17 == crossing_fit_half_width(277)
    assert crossing_fit_half_width(2500) == 32
    assert crossing_fit_half_width(840, 1) == crossing_fit_half_width(840) == 32


def test_monitor_windows_whole_repeats_and_fits_within_one_cycle():
    tri = FilteredTriangle(F_HZ, sample_rate_hz=FS)
    period = tri.period_samples
    assert (period, tri.cycles_per_period) == (2500, 9)
    core = MonitorCore({**defaults("tracking_monitor"), "discard_periods": 1, "window_periods": 0})
    core.set_trajectory(period, 0, 0, FS, frequency_hz=F_HZ)
    assert core.cycles_per_period == 9
    reports = []
    for first in range(0, 30 * period, BLOCK):
        reports += core.add("desired", first, tri.samples(first, BLOCK), FS)
        reports += core.add("measured", first, tri.samples(first - DELAY, BLOCK), FS)
    # Windows of about 0.2 s of whole periods: ceil(0.2 s * 25 periods/s) = 5 periods, 45 cycles.
    assert len(reports) >= 4
    one_window = tri.samples(period, 5 * period), tri.samples(period - DELAY, 5 * period)
    one_cycle_fit = tracking_stats(*one_window, period, 4.0, fit_half_width=17).hysteresis_width_um
    repeat_fit = tracking_stats(*one_window, period, 4.0, fit_half_width=32).hysteresis_width_um
    assert abs(repeat_fit - one_cycle_fit) > 0.04 * one_cycle_fit   # the fit length matters here
    for r in reports:
        assert r.periods == 5 and r.window_samples == 5 * period and r.first_sample % period == 0
        assert r.samples_missing == 0
        assert r.rising_crossings == r.falling_crossings == 45
        # (1e-3: the crossing at a window's first sample is fitted on one side only in the stream)
        assert r.hysteresis_width_um == pytest.approx(one_cycle_fit, rel=1e-3)
    assert np.isfinite(one_cycle_fit) and one_cycle_fit > 0.3
