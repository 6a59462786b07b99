"""Tracking analysis of a recorded run, from its rosbag2 bag alone.

A bag from our recorder (or from ``ros2 bag record``) of ``desired_position``,
``amplifier_input``, ``measured_position`` and, with the emulated hardware, ``drive``, is enough
to recompute every number of a run. ``drive`` is optional: on real hardware (a DAQ driver) there is
no drive topic, and the analysis reports the drive keys as None.
"""

from __future__ import annotations

import numpy as np

from piezo_bringup.bagio import load_waveforms
from piezo_bringup.tracking import crossing_fit_half_width, tracking_stats

__all__ = ["REQUIRED_TOPICS", "RUN_TOPICS", "AnalysisError", "analyse_bag", "run_window", "steady_state_stats"]

RUN_TOPICS = ("desired_position", "measured_position", "amplifier_input", "drive")
REQUIRED_TOPICS = ("desired_position", "measured_position", "amplifier_input")


class AnalysisError(RuntimeError):
    """The bag does not hold what the analysis needs (a topic, enough samples)."""


def run_window(bag_dir, frequency_hz: float, discard_periods: int, periods: int):
    """The steady-state window of a recorded run, shared by the analysis and the figures.

    Returns ``(start, period, arrays, series)``: the window's first sample and the period
    [samples], ``{topic: samples}`` over ``[start, start + periods * period)`` for the topics of
    RUN_TOPICS the bag holds (NaN where a topic has no sample), and the loaded WaveformSeries by
    topic name. ``drive`` may be absent (real hardware).
    """
    loaded = load_waveforms(bag_dir)
    series = {}
    for topic in RUN_TOPICS:
        found = [s for name, s in loaded.items() if name.rsplit("/", 1)[-1] == topic]
        if found:
            series[topic] = found[0]
        elif topic in REQUIRED_TOPICS:
            raise AnalysisError(f"bag {bag_dir} has no {topic} topic (recorded: {sorted(loaded)})")
    period = int(round(series["desired_position"].sample_rate / frequency_hz))
    start = series["desired_position"].first_sample + discard_periods * period
    stop = start + periods * period
    arrays = {}
    for topic, s in series.items():
        out = np.full(stop - start, np.nan)
        a, b = max(start, s.first_sample), min(stop, s.end_sample)
        if b > a:
            out[a - start:b - start] = s.samples[a - s.first_sample:b - s.first_sample]
        arrays[topic] = out
    return start, period, arrays, series


def steady_state_stats(desired, measured, period: int, start: int, range_um: float = 4.0):
    """Tracking statistics of a window of whole periods, with the noise-robust width estimate."""
    return tracking_stats(desired, measured, period, range_um, first_sample=start, phase_origin_sample=start,
                          fit_half_width=crossing_fit_half_width(period))


def analyse_bag(bag_dir, frequency_hz: float, discard_periods: int, periods: int, range_um: float = 4.0) -> dict:
    """Tracking statistics of a recorded run, from the bag alone.

    Raises AnalysisError when the bag lacks a required topic, the measured stream ends before the
    window does, or no sample could be compared: a run that measured nothing has no result.
    """
    start, period, arrays, series = run_window(bag_dir, frequency_hz, discard_periods, periods)
    measured, desired, u = series["measured_position"], series["desired_position"], series["amplifier_input"]
    drive = series.get("drive")
    stop = start + periods * period
    if measured.end_sample < stop:
        raise AnalysisError(f"measured_position ends at sample {measured.end_sample}, the analysis needs {stop} "
                            f"({measured.n_blocks} blocks measured)")
    stats = steady_state_stats(arrays["desired_position"], arrays["measured_position"], period, start, range_um)
    if stats.samples_compared == 0 or not np.isfinite(stats.rms_error_percent):
        raise AnalysisError(f"bag {bag_dir}: no sample of the window {start}..{stop} could be compared")
    width_um = stats.hysteresis_width_um
    blocks = {"desired_position": desired.n_blocks, "amplifier_input": u.n_blocks,
              "measured_position": measured.n_blocks}
    if drive is not None:
        blocks["drive"] = drive.n_blocks
    return {
        "rms_error_percent": float(stats.rms_error_percent),
        "max_error_percent": float(stats.max_error_percent),
        "hysteresis_width_percent": float(100 * width_um / range_um),
        "hysteresis_width_um": float(width_um),
        "peak_input_v": float(np.nanmax(np.abs(arrays["amplifier_input"]))),
        "peak_drive": float(np.nanmax(np.abs(arrays["drive"]))) if drive is not None else None,
        "drive_unit": drive.unit if drive is not None else None,
        "discarded_periods": int(discard_periods),
        "measured_periods": int(periods),
        "samples_compared": int(stats.samples_compared),
        "samples_missing": int(stats.samples_missing),
        "blocks": blocks,
        "gaps": {"desired_position": len(desired.gaps), "measured_position": len(measured.gaps)},
    }
