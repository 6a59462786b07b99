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

__all__ = ["REQUIRED_TOPICS", "RUN_TOPICS", "AnalysisError", "LostSamples", "analyse_bag", "complete_windows",
           "load_run", "missing_ranges", "run_window", "steady_state_stats", "window"]

RUN_TOPICS = ("desired_position", "measured_position", "amplifier_input", "drive")
REQUIRED_TOPICS = ("desired_position", "measured_position", "amplifier_input")


class AnalysisError(RuntimeError):
    """The bag does not hold what the analysis needs (a topic, enough samples)."""


class LostSamples(AnalysisError):
    """The run lost samples inside the window an analysis needs; the message says how many and where."""


def load_run(bag_dir, topics, optional=("drive",)) -> dict:
    """``{topic: WaveformSeries}`` of a recorded run, by the topics' last name component.

    Every experiment reads its run through here. Raises AnalysisError when a topic not in
    ``optional`` was not recorded.
    """
    loaded = load_waveforms(bag_dir)
    out = {}
    for topic in topics:
        found = [s for name, s in loaded.items() if name.rsplit("/", 1)[-1] == topic]
        if found:
            out[topic] = found[0]
        elif topic not in optional:
            raise AnalysisError(f"bag {bag_dir} has no {topic} topic (recorded: {sorted(loaded)})")
    return out


def missing_ranges(series, start: int, stop: int) -> list[tuple[int, int]]:
    """``(first_sample, length)`` of each range of ``[start, stop)`` that no recorded block covered.

    Before the series' first sample, in its gaps and after its end: a block lost anywhere (by the
    transport, the recorder or a stalled producer) shows as one of these.
    """
    holes = []
    edges = [(start, series.first_sample)] + [(a, a + n) for a, n in series.gaps] + [(series.end_sample, stop)]
    for a, b in edges:
        a, b = max(a, start), min(b, stop)
        if b > a:
            holes.append((a, b - a))
    return holes


def window(series, start: int, stop: int) -> np.ndarray:
    """Samples ``[start, stop)`` of a series, always ``stop - start`` long; NaN where none was recorded."""
    out = np.full(stop - start, np.nan)
    a, b = max(start, series.first_sample), min(stop, series.end_sample)
    if b > a:
        out[a - start:b - start] = series.samples[a - series.first_sample:b - series.first_sample]
    return out


def _describe_loss(topic: str, holes: list[tuple[int, int]], sample_rate: float) -> str:
    lost = sum(n for _, n in holes)
    shown = ", ".join(f"{a}..{a + n} ({n} samples)" for a, n in holes[:3])
    more = f" and {len(holes) - 3} more" if len(holes) > 3 else ""
    return f"{topic}: {lost} samples ({lost / sample_rate * 1e3:.1f} ms) missing at {shown}{more}"


def complete_windows(series: dict, start: int, stop: int, topics=None) -> dict:
    """``{topic: samples [start, stop)}`` of every topic, or LostSamples naming what was lost.

    Parameters
    ----------
    series : dict
        ``{topic: WaveformSeries}`` (:func:`load_run`).
    start, stop : int
        The analysed window [samples].
    topics : iterable of str, optional
        Topics that must be complete; default every topic of ``series``.

    Raises
    ------
    LostSamples
        With, for each incomplete topic, how many samples are missing and at which sample indices.

    """
    topics = list(series) if topics is None else [t for t in topics if t in series]
    losses = []
    for topic in topics:
        holes = missing_ranges(series[topic], start, stop)
        if holes:
            losses.append(_describe_loss(topic, holes, series[topic].sample_rate))
    if losses:
        raise LostSamples(f"the run lost samples in the analysed window {start}..{stop}: " + "; ".join(losses)
                          + ". Run it again (and see the nodes' diagnostics for where they were lost)")
    return {t: window(series[t], start, stop) for t in topics}


def run_window(bag_dir, frequency_hz: float, discard_periods: int, periods: int):
    """The steady-state window of a recorded run, shared by the analysis and the figures.

    Returns ``(start, period, arrays, series)``: the window's first sample and the period
    [samples], ``{topic: samples}`` over ``[start, start + periods * period)`` for the topics of
    RUN_TOPICS the bag holds (NaN where a topic has no sample), and the loaded WaveformSeries by
    topic name. ``drive`` may be absent (real hardware).
    """
    series = load_run(bag_dir, RUN_TOPICS, optional=[t for t in RUN_TOPICS if t not in REQUIRED_TOPICS])
    period = int(round(series["desired_position"].sample_rate / frequency_hz))
    start = series["desired_position"].first_sample + discard_periods * period
    stop = start + periods * period
    arrays = {topic: window(s, start, stop) for topic, s in series.items()}
    return start, period, arrays, series


def steady_state_stats(desired, measured, period: int, start: int, range_um: float = 4.0):
    """Tracking statistics of a window of whole periods, with the noise-robust width estimate."""
    return tracking_stats(desired, measured, period, range_um, first_sample=start, phase_origin_sample=start,
                          fit_half_width=crossing_fit_half_width(period))


def analyse_bag(bag_dir, frequency_hz: float, discard_periods: int, periods: int, range_um: float = 4.0) -> dict:
    """Tracking statistics of a recorded run, from the bag alone.

    Raises AnalysisError when the bag lacks a required topic or no sample could be compared (a run
    that measured nothing has no result), LostSamples when a recorded topic lost samples in the
    window (how many, where).
    """
    start, period, arrays, series = run_window(bag_dir, frequency_hz, discard_periods, periods)
    measured, desired, u = series["measured_position"], series["desired_position"], series["amplifier_input"]
    drive = series.get("drive")
    stop = start + periods * period
    complete_windows(series, start, stop)   # LostSamples if any recorded topic lost samples in the window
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
