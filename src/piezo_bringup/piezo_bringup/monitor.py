"""The tracking monitor as a stream (pure): desired and measured blocks in, window statistics out.

:class:`MonitorCore` is what the ``tracking_monitor`` node runs. It aligns the two streams by
``first_sample`` (:class:`~piezo_bringup.tracking.TrackingAligner`) on windows of whole periods of
the trajectory the generator announces (``trajectory`` topic): period P, and the sample from which
it holds. Windows start on the period grid j P after that sample and its cross-fade, and the first
``discard_periods`` are skipped (the transient). P is the trajectory's whole-sample repeat, P f / fs
cycles of its frequency f (one where fs / f is an integer): windows and the discarded transient are
whole repeats, the crossing fit of the hysteresis width spans part of one cycle. Until a
trajectory is announced, windows are ``window_samples`` long.

It resynchronises by itself: a stream that restarts (its sequencer says so) or jumps ahead by more
than the aligner can hold starts a new segment at the next period boundary, so one block with an
absurd index costs a few windows, never the rest of the run. A trajectory changed at run time ends
the current segment where the change takes effect; windows that straddle it are dropped.
"""

from __future__ import annotations

import math

from piezo_waveform import WARN, BlockIntake, BlockSequencer

from piezo_bringup.aligner import TrackingAligner
from piezo_bringup.crossings import crossing_fit_half_width
from piezo_bringup.tracking import TrackingStats

__all__ = ["MonitorCore"]

STREAMS = ("desired", "measured")


class _Segment:
    __slots__ = ("aligner", "start", "end")

    def __init__(self, aligner: TrackingAligner, start: int, end: int | None = None):
        self.aligner, self.start, self.end = aligner, int(start), end


class MonitorCore:
    """Window statistics of measured against desired position (see the module notes).

    Parameters
    ----------
    params : dict
        The monitor's parameters (``piezo_model.parameters.MONITOR``).
    report : callable, optional
        ``report(kind, detail, level, count)``.

    """

    def __init__(self, params: dict, report=None):
        self.params = dict(params)
        self.report = report or (lambda kind, detail, level, count: None)
        self.intakes = {s: BlockIntake(BlockSequencer(None, {"position": {"um"}}), self.report, stream=s,
                                       hold_nonfinite=False) for s in STREAMS}
        self.period_samples: int | None = None
        self.cycles_per_period = 1
        self.trajectory_first = 0
        self.transition = 0
        self.sample_rate: float | None = None
        self.position = {s: None for s in STREAMS}    # one past the last sample received, per stream
        self.segments: list[_Segment] = []
        self.resyncs = 0
        self.blocks = {s: 0 for s in STREAMS}

    # ------------------------------------------------------------------ set-up
    def _window_periods(self) -> int:
        if self.params["window_periods"]:
            return int(self.params["window_periods"])
        if self.period_samples and self.sample_rate:
            repeat_hz = self.sample_rate / self.period_samples   # whole periods of about 0.2 s
            return max(1, math.ceil(0.2 * repeat_hz))
        return 1

    def _aligner(self, from_sample: int) -> _Segment:
        p = self.period_samples
        if p:
            origin = -(-int(from_sample) // p) * p
            aligner = TrackingAligner(p, window_periods=self._window_periods(), range_um=self.params["range_um"],
                                      offset_um=self.params["offset_um"], phase_origin_sample=origin,
                                      discard_samples=self.params["discard_periods"] * p,
                                      fit_half_width=crossing_fit_half_width(p, self.cycles_per_period))
        else:
            origin = int(from_sample)
            aligner = TrackingAligner(None, window_samples=self.params["window_samples"],
                                      range_um=self.params["range_um"], offset_um=self.params["offset_um"],
                                      phase_origin_sample=origin)
        return _Segment(aligner, origin)

    def set_trajectory(self, period_samples: int, first_sample: int, transition_samples: int = 0,
                       sample_rate: float | None = None, frequency_hz: float = 0.0) -> list[TrackingStats]:
        """A trajectory announced by the generator: new windows from where it takes full effect.

        ``frequency_hz`` (TrajectoryInfo's) gives the cycles per period, round(P f / fs); 0: one.
        """
        self.period_samples = int(period_samples) or None
        self.trajectory_first, self.transition = int(first_sample), int(transition_samples)
        if sample_rate:
            self.sample_rate = float(sample_rate)
        cycles = (self.period_samples * float(frequency_hz) / self.sample_rate
                  if self.period_samples and frequency_hz and self.sample_rate else 1.0)
        self.cycles_per_period = max(1, round(cycles))
        start = self.trajectory_first + self.transition
        out = []
        for seg in self.segments:
            if seg.end is None:
                seg.end = self.trajectory_first
        out += self._retire()
        self.segments.append(self._aligner(start))
        return out

    def reconfigure(self, changes: dict) -> list[TrackingStats]:
        """Parameter changes (range, offset, windows, discard) take effect from the next period boundary."""
        self.params.update(changes)
        pos = [p for p in self.position.values() if p is not None]
        start = max(pos) if pos else self.trajectory_first + self.transition
        for seg in self.segments:
            if seg.end is None:
                seg.end = start
        out = self._retire()
        self.segments.append(self._aligner(start))
        return out

    # ------------------------------------------------------------------ streams
    def add(self, stream: str, first_sample: int, samples, sample_rate: float, quantity: str = "position",
            unit: str = "um") -> list[TrackingStats]:
        """One desired or measured block -> the windows it completes."""
        intake = self.intakes[stream]
        accepted = intake.accept(first_sample, samples, sample_rate, quantity, unit)
        if accepted is None:
            return []
        self.blocks[stream] += 1
        if self.sample_rate is None:
            self.sample_rate = float(sample_rate)
        first, data = accepted.first_sample, accepted.samples
        out = []
        if not self.segments:
            self.segments.append(self._aligner(self.trajectory_first + self.transition
                                               if self.period_samples else first))
        horizon = self.segments[-1].aligner.window_length_samples * self.segments[-1].aligner.max_pending_windows
        jumped = accepted.verdict.kind == "restart" or (accepted.verdict.kind == "gap"
                                                        and accepted.verdict.missing > horizon)
        if jumped:
            out += self._resync(stream, first)
        self.position[stream] = first + len(data)
        for seg in self.segments:
            a, b = first, first + len(data)
            if seg.end is not None:
                b = min(b, seg.end)
            if b <= a:
                continue
            add = seg.aligner.add_desired if stream == "desired" else seg.aligner.add_measured
            out += add(a, data[: b - a])
        return out + self._retire()

    def _resync(self, stream: str, first: int) -> list[TrackingStats]:
        self.resyncs += 1
        self.report("resync", f"{stream}_position jumped to sample {first}: windows start again at the next period "
                    "boundary", WARN, 1)
        out = []
        for seg in self.segments:
            out += seg.aligner.flush_before(seg.start)   # nothing: the old windows are not statistics
        self.segments = [self._aligner(first)]
        return out

    def _retire(self) -> list[TrackingStats]:
        """Close segments both streams have passed the end of."""
        out, keep = [], []
        pos = [p for p in self.position.values()]
        for seg in self.segments:
            if seg.end is not None and all(p is not None and p >= seg.end for p in pos):
                out += seg.aligner.flush_before(seg.end)
            else:
                keep.append(seg)
        self.segments = keep
        return out
