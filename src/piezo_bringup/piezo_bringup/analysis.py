"""Tracking analysis of a recorded run, from its rosbag2 bag alone.

A bag from our recorder (or from ``ros2 bag record``) of ``desired_position``,
``amplifier_input``, ``measured_position`` and, with the emulated hardware, ``drive``, is enough
to recompute every number of a run. ``drive`` is optional: on real hardware (a DAQ driver) there is
no drive topic, and the analysis reports the drive keys as None.
"""

from __future__ import annotations

import numpy as np
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.errors import ReaderError

from piezo_bringup.bagio import WaveformSeries, load_waveforms, waveform_typestore
from piezo_bringup.bagrepair import scan_bag
from piezo_bringup.tracking import crossing_fit_half_width, tracking_stats

__all__ = ["REQUIRED_TOPICS", "RUN_TOPICS", "AnalysisError", "LostSamples", "analyse_bag", "bag_topics",
           "bag_trajectory", "complete_windows", "load_run", "missing_ranges", "missing_topics", "replay_pace",
           "run_window", "steady_state_stats", "window"]

TRAJECTORY_MSGTYPE = "piezo_msgs/msg/TrajectoryInfo"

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
    missing = [t for t in topics if t not in out and t not in optional]
    if missing:
        raise AnalysisError(f"bag {bag_dir} has no {', '.join(missing)} topic{'s' if len(missing) > 1 else ''} "
                            f"with messages (recorded: {sorted(loaded)})")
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


def run_window(bag_dir, frequency_hz: float, discard_periods: int, periods: int, first_sample: int | None = None):
    """The steady-state window of a recorded run, shared by the analysis and the figures.

    Returns ``(start, period, arrays, series)``: the window's first sample and the period
    [samples], ``{topic: samples}`` over ``[start, start + periods * period)`` for the topics of
    RUN_TOPICS the bag holds (NaN where a topic has no sample), and the loaded WaveformSeries by
    topic name. ``drive`` may be absent (real hardware). The window starts ``discard_periods``
    periods after the first desired sample, or at ``first_sample`` when given.
    """
    series = load_run(bag_dir, RUN_TOPICS, optional=[t for t in RUN_TOPICS if t not in REQUIRED_TOPICS])
    period = int(round(series["desired_position"].sample_rate / frequency_hz))
    if first_sample is None:
        start = series["desired_position"].first_sample + discard_periods * period
    else:
        start = int(first_sample)
    stop = start + periods * period
    arrays = {topic: window(s, start, stop) for topic, s in series.items()}
    return start, period, arrays, series


def steady_state_stats(desired, measured, period: int, start: int, range_um: float = 4.0):
    """Tracking statistics of a window of whole periods, with the noise-robust width estimate."""
    return tracking_stats(desired, measured, period, range_um, first_sample=start, phase_origin_sample=start,
                          fit_half_width=crossing_fit_half_width(period))


def analyse_bag(bag_dir, frequency_hz: float, discard_periods: int, periods: int, range_um: float = 4.0,
                first_sample: int | None = None) -> dict:
    """Tracking statistics of a recorded run, from the bag alone.

    Raises AnalysisError when the bag lacks a required topic or no sample could be compared (a run
    that measured nothing has no result), LostSamples when a recorded topic lost samples in the
    window (how many, where).
    ``first_sample`` places the window as :func:`run_window` does.
    """
    start, period, arrays, series = run_window(bag_dir, frequency_hz, discard_periods, periods, first_sample)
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


def bag_topics(bag_dir) -> dict[str, str]:
    """``{topic: message type}`` of a bag (its metadata, or the storage file of an unclosed one)."""
    try:
        with Reader(bag_dir) as reader:
            return {c.topic: c.msgtype for c in reader.connections}
    except (ReaderError, FileNotFoundError, KeyError, ValueError):
        return dict(scan_bag(bag_dir).topics)


def missing_topics(topics, required=REQUIRED_TOPICS) -> list[str]:
    """The names of ``required`` that no topic of ``topics`` ends with (any namespace)."""
    have = {t.rsplit("/", 1)[-1] for t in topics}
    return [t for t in required if t not in have]


def _trajectory_infos(bag_dir) -> list:
    """The TrajectoryInfo messages of a bag, in recording order (none if it has no such topic)."""
    typestore = waveform_typestore()
    try:
        with Reader(bag_dir) as reader:
            conns = [c for c in reader.connections if c.msgtype == TRAJECTORY_MSGTYPE]
            if not conns:   # (an empty selection would mean every connection to rosbags)
                return []
            return [typestore.deserialize_cdr(raw, c.msgtype) for c, _, raw in reader.messages(connections=conns)]
    except (ReaderError, FileNotFoundError, KeyError, ValueError):
        return []


def estimate_period(samples: np.ndarray) -> int:
    """Fundamental period [samples] of a periodic signal: the spectral peak, refined on the sample grid.

    The longest NaN-free stretch is used. The peak of the spectrum gives the period to within a
    bin; the whole-sample period that best repeats the signal (least mean |x[n + P] - x[n]|) is
    taken within 10 % of it. Raises AnalysisError for a stretch shorter than two periods.
    """
    x = np.asarray(samples, float)
    ok = np.concatenate(([False], np.isfinite(x), [False]))
    edges = np.flatnonzero(np.diff(ok.astype(np.int8)))
    starts, stops = edges[::2], edges[1::2]
    if not len(starts):
        raise AnalysisError("the desired signal has no sample")
    k = int(np.argmax(stops - starts))
    x = x[starts[k]:stops[k]]
    spectrum = np.abs(np.fft.rfft(x - x.mean()))
    if len(spectrum) < 3 or not np.any(spectrum[1:]):
        raise AnalysisError("the desired signal is constant: no period to analyse")
    peak = 1 + int(np.argmax(spectrum[1:]))
    guess = len(x) / peak
    candidates = [p for p in range(max(2, int(0.9 * guess)), int(1.1 * guess) + 2) if 2 * p <= len(x)]
    if not candidates:
        raise AnalysisError(f"the desired signal holds {len(x)} contiguous samples: less than two periods")
    return min(candidates, key=lambda p: float(np.mean(np.abs(x[p:] - x[:-p]))))


def bag_trajectory(bag_dir, desired: WaveformSeries) -> dict:
    """Frequency, period and range of the trajectory a bag recorded, from the bag itself.

    The generator's ``trajectory`` topic (TrajectoryInfo) describes it, the last description
    being the one in effect at the end (its ``first_sample`` plus its cross-fade is where it
    holds from). Without that topic (a ``ros2 bag record`` of a few topics) the period is
    estimated from ``desired`` (:func:`estimate_period`), the range is its peak-to-peak and the
    periods are counted from the first recorded sample.

    Returns
    -------
    dict
        ``frequency_hz``, ``period_samples`` (the whole-sample repeat), ``cycles_per_period`` (cycles
        of ``frequency_hz`` in it), ``range_um``, ``kind``, ``holds_from_sample``
        (first sample the description is valid for), ``phase_origin_sample`` (a sample where a
        period starts) and ``source`` (``"trajectory topic"`` or ``"desired signal"``).

    """
    fs = desired.sample_rate
    infos = [i for i in _trajectory_infos(bag_dir) if float(i.frequency_hz) > 0]
    if infos:
        info = infos[-1]
        f = float(info.frequency_hz)
        period = int(info.period_samples) or int(round(fs / f))   # 0: no whole-sample period; as run_window
        # The period is the whole-sample repeat, k = P f / fs cycles (k = 1 where fs / f is an integer).
        cycles = max(1, round(period * f / fs)) if info.period_samples else 1
        return {"frequency_hz": f, "period_samples": period, "cycles_per_period": cycles,
                "range_um": 2 * float(info.amplitude_um),
                "kind": str(info.kind), "holds_from_sample": int(info.first_sample) + int(info.transition_samples),
                "phase_origin_sample": 0, "source": "trajectory topic"}
    period = estimate_period(desired.samples)
    finite = desired.samples[np.isfinite(desired.samples)]
    return {"frequency_hz": fs / period, "period_samples": period, "cycles_per_period": 1,
            "range_um": float(finite.max() - finite.min()),
            "kind": "unknown", "holds_from_sample": desired.first_sample,
            "phase_origin_sample": desired.first_sample, "source": "desired signal"}


#: |pace - 1| up to which a recording counts as made at the sample clock's pace.
REALTIME_PACE_TOLERANCE = 0.02


def replay_pace(bag_dir, topic: str = "desired_position") -> dict:
    """How ``ros2 bag play`` would deliver a recorded Waveform stream, against the sample clock.

    rosbag2 replays every message at its recorded (receive) time, offset to now, and leaves the
    messages as they are: ``first_sample`` and the header stamps keep their recorded values. Our
    nodes place blocks by ``first_sample``; a hardware side in real time plays sample n at
    t0 + (n - n0) / fs. A replay feeds it correctly only if the recording was made at the sample
    clock's pace, i.e. of a graph in real time; a batch run's bag (as fast as the graph went)
    comes back in bursts, and a real-time FIFO drops what comes late and re-anchors on what comes
    far early. A graph in batch mode takes either.

    Returns
    -------
    dict
        ``blocks``, ``signal_s`` (sample span / fs), ``recorded_s`` (first to last receive time),
        ``pace`` (sample-clock time per receive time, the slope of a line fitted through the blocks:
        1 for real time), ``realtime`` (pace within
        :data:`REALTIME_PACE_TOLERANCE` of 1), ``max_early_s`` / ``max_late_s`` (largest
        lead and lag of a block's receive time against its place on the sample clock, from the
        first block).

    """
    typestore = waveform_typestore()
    blocks = []
    with Reader(bag_dir) as reader:
        conns = [c for c in reader.connections if c.topic.rsplit("/", 1)[-1] == topic]
        if not conns:
            raise AnalysisError(f"bag {bag_dir} has no {topic} topic")
        for conn, log_ns, raw in reader.messages(connections=conns):
            msg = typestore.deserialize_cdr(raw, conn.msgtype)
            blocks.append((int(log_ns), int(msg.first_sample), len(msg.samples), float(msg.sample_rate)))
    if len(blocks) < 2:
        raise AnalysisError(f"bag {bag_dir}: {len(blocks)} {topic} block(s): no pace to measure")
    log_s = (np.array([b[0] for b in blocks], float) - blocks[0][0]) / 1e9
    fs = blocks[0][3]
    clock_s = (np.array([b[1] for b in blocks], float) - blocks[0][1]) / fs
    signal_s = (max(b[1] + b[2] for b in blocks) - min(b[1] for b in blocks)) / fs
    recorded_s = float(log_s[-1])
    # Receive time against place on the sample clock, fitted by a line: a real-time generator
    # sends its lead at once at the start, then one block per block duration.
    slope = float(np.polyfit(clock_s, log_s, 1)[0]) if clock_s[-1] > 0 else 0.0
    pace = 1.0 / slope if slope > 0 else float("inf")
    lag = log_s - clock_s
    return {"blocks": len(blocks), "signal_s": signal_s, "recorded_s": recorded_s, "pace": pace,
            "realtime": abs(pace - 1) <= REALTIME_PACE_TOLERANCE, "max_early_s": float(max(0.0, -lag.min())),
            "max_late_s": float(max(0.0, lag.max()))}
