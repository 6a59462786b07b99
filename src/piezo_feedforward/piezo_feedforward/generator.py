"""The trajectory generator as a stream (pure): contiguous blocks of y_d, paced, and described.

:class:`GeneratorCore` is what the ``trajectory_generator`` node runs:

- every block is a pure function of its sample indices (:mod:`piezo_feedforward.trajectories`), so
  blocks are contiguous by construction and periods lie on the grid k P of sample 0;
- a trajectory changed at run time takes effect at the next block boundary, cross-faded over
  ``transition_s`` (``piezo_waveform.fades``), and is described anew (:meth:`describe`);
- **real time**: block k leaves at t0 + (first_k - first_0) / fs - ``lead_s``. A generator that fell
  more than ``max_lag_s`` behind (it was stopped, starved of CPU) does not send the past: it skips
  ahead to the block due now and reports the skipped samples;
- **batch**: as fast as the graph goes, but never more than ``max_blocks_ahead`` blocks ahead of
  the last measured block (credit-based flow control). Only a measured block inside what was
  sent moves the credit: a measured index from the future or from another stream is ignored and
  counted, so it cannot start a runaway.
"""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
from piezo_waveform.fades import fade_weight

from piezo_feedforward.raster import RASTER_KINDS, raster_axis
from piezo_feedforward.trajectories import make_trajectory

__all__ = ["GeneratorCore", "TrajectoryDescription", "build_trajectory", "parse_topic_counts"]

TRAJECTORY_PARAMS = ("trajectory", "frequency_hz", "amplitude_um", "offset_um", "harmonics", "f_min_hz", "f_max_hz",
                     "n_lines", "period_s", "seed", "waveform_file", "steps", "flyback_fraction", "raster_lines",
                     "raster_pixels_per_line", "raster_line_rate_hz", "raster_scan_size_um", "raster_offset_um",
                     "raster_fast_shape", "raster_slow_shape", "raster_step_fraction", "raster_flyback_lines")
#: RasterScan's arguments that the generator's ``raster_*`` parameters set (the rest: sample rate, harmonics).
_RASTER_ARGS = ("lines", "pixels_per_line", "line_rate_hz", "fast_shape", "slow_shape", "step_fraction",
                "flyback_lines", "scan_size_um", "offset_um")
_RASTER_NAMES = re.compile(r"(?<![\w])(" + "|".join(_RASTER_ARGS) + r")(?![\w])")


def _build_raster(kind: str, params: dict):
    """One axis of the raster the ``raster_*`` parameters describe; RasterScan's reasons, in the parameters' names."""
    raster = {name: params["raster_" + name] for name in _RASTER_ARGS}
    try:
        return raster_axis(kind, harmonics=params["harmonics"], sample_rate_hz=params["sample_rate_hz"], **raster)
    except ValueError as exc:
        raise ValueError(f"trajectory {kind!r}: " + _RASTER_NAMES.sub(r"raster_\1", str(exc))) from None


def build_trajectory(params: dict):
    """The trajectory object the generator's parameters describe (raises ValueError with a reason)."""
    kind = params["trajectory"]
    fs = params["sample_rate_hz"]
    common = dict(amplitude_um=params["amplitude_um"], offset_um=params["offset_um"], sample_rate_hz=fs)
    if kind == "triangle":
        return make_trajectory("triangle", frequency_hz=params["frequency_hz"], harmonics=params["harmonics"],
                               **common)
    if kind == "sine":
        return make_trajectory("sine", frequency_hz=params["frequency_hz"], **common)
    if kind == "multisine":
        return make_trajectory("multisine", f_min_hz=params["f_min_hz"], f_max_hz=params["f_max_hz"],
                               n_lines=params["n_lines"], period_samples=int(round(params["period_s"] * fs)),
                               seed=params["seed"], **common)
    if kind == "chirp":
        return make_trajectory("chirp", f0_hz=params["f_min_hz"], f1_hz=params["f_max_hz"],
                               duration_s=params["period_s"], **common)
    if kind == "file":
        if not params["waveform_file"]:
            raise ValueError("trajectory 'file' needs waveform_file")
        return make_trajectory("file", path=params["waveform_file"], sample_rate_hz=fs, offset_um=params["offset_um"])
    if kind == "ramp":
        return make_trajectory("ramp", frequency_hz=params["frequency_hz"],
                               flyback_fraction=params["flyback_fraction"], **common)
    if kind == "staircase":
        return make_trajectory("staircase", frequency_hz=params["frequency_hz"], steps=params["steps"],
                               flyback_fraction=params["flyback_fraction"], **common)
    if kind in RASTER_KINDS:
        return _build_raster(kind, params)
    raise ValueError(f"unknown trajectory {kind!r}")


def parse_topic_counts(entries) -> list[tuple[str, int]]:
    """``wait_for_topics`` entries ``'topic'`` or ``'topic:N'`` -> ``[(topic, N)]`` (N >= 1; empty entries skipped).

    The count matters when readers outside the chain (a recorder, a test probe) subscribe a
    topic before the node that really consumes it is active.
    """
    out = []
    for entry in entries:
        text = str(entry).strip()
        topic, sep, count = text.rpartition(":")
        if not sep:
            topic = text
        if not topic:
            continue
        n = 1
        if sep:
            try:
                n = int(count)
            except ValueError:
                raise ValueError(f"wait_for_topics entry {entry!r}: expected 'topic' or 'topic:N'") from None
            if n < 1:
                raise ValueError(f"wait_for_topics entry {entry!r}: N must be >= 1")
        out.append((topic, n))
    return out


@dataclasses.dataclass(frozen=True)
class TrajectoryDescription:
    """What ``piezo_msgs/TrajectoryInfo`` carries (see that message).

    ``period_samples`` is the whole-sample repeat, ``frequency_hz`` the fundamental f: the repeat
    holds round(period_samples * frequency_hz / sample_rate) cycles (1 where fs / f is an integer).
    """

    kind: str
    sample_rate: float
    frequency_hz: float
    period_samples: int
    first_sample: int
    transition_samples: int
    amplitude_um: float
    offset_um: float


class GeneratorCore:
    """Blocks of ``desired_position`` with pacing (see the module notes).

    Parameters
    ----------
    params : dict
        The generator's parameters (``piezo_model.parameters.GENERATOR``).
    start_sample : int
        Index of the first block (the node resolves ``start_sample: -1`` from the wall clock).

    """

    def __init__(self, params: dict, start_sample: int):
        self.params = dict(params)
        self.fs = float(self.params["sample_rate_hz"])
        self.block = int(self.params["block_size"])
        self.trajectory = build_trajectory(self.params)
        self._old = None
        self._fade_start = 0
        self._fade_len = 0
        self.first_sample = int(start_sample)
        self.next_sample = int(start_sample)
        self.description = self._describe(self.first_sample, 0)
        # Whole blocks only: downstream filters emit whole segments, so a short last block
        # would wait for samples that never come.
        duration = self.params["duration_s"]
        self.total_samples = (-(-int(round(duration * self.fs)) // self.block) * self.block) if duration > 0 else None
        self.blocks_sent = 0
        self.skipped_samples = 0
        self.measured_end: int | None = None
        self.measured_ignored = 0
        self.t0: float | None = None
        self.s0 = self.first_sample

    # ---------------------------------------------------------------- description
    def _describe(self, first_sample: int, transition: int) -> TrajectoryDescription:
        t = self.trajectory
        period = int(t.period_samples or 0)
        # The period is the whole-sample repeat: k = cycles_per_period cycles of the fundamental f
        # (k = 1 where fs / f is an integer), so f = k fs / P; consumers get k back as P f / fs.
        freq = t.cycles_per_period * self.fs / period if period else 0.0
        amplitude, offset = self.params["amplitude_um"], self.params["offset_um"]
        if self.params["trajectory"] in RASTER_KINDS:   # the raster's own: half its scan size, its centre
            amplitude, offset = t.amplitude_um, t.offset_um
        return TrajectoryDescription(self.params["trajectory"], self.fs, float(freq), period, int(first_sample),
                                     int(transition), float(amplitude), float(offset))

    def describe(self) -> TrajectoryDescription:
        return self.description

    def rebase(self, start_sample: int) -> None:
        """Move the first block to ``start_sample``; only before any block was sent.

        The real-time generator takes its first index from the wall clock when it starts streaming,
        not when it was built, so that the stream's index is the clock's however long it waited for
        its readers.
        """
        if self.blocks_sent:
            raise RuntimeError("rebase after the stream started")
        shift = int(start_sample) - self.first_sample
        self.first_sample = self.next_sample = self.s0 = int(start_sample)
        self._fade_start += shift
        self.description = dataclasses.replace(self.description, first_sample=self.first_sample)

    def change(self, changes: dict) -> TrajectoryDescription:
        """A new trajectory from the next block on, cross-faded; raises ValueError (nothing changes) if invalid."""
        trial = dict(self.params)
        trial.update(changes)
        new = build_trajectory(trial)
        self.params = trial
        self._old, self.trajectory = self.trajectory, new
        self._fade_start = self.next_sample
        self._fade_len = max(1, int(round(self.params["transition_s"] * self.fs)))
        self.description = self._describe(self.next_sample, self._fade_len)
        return self.description

    # ---------------------------------------------------------------- blocks
    @property
    def done(self) -> bool:
        return self.total_samples is not None and self.next_sample - self.first_sample >= self.total_samples

    def _samples(self, n0: int, n: int) -> np.ndarray:
        y = self.trajectory.samples(n0, n)
        if self._old is not None:
            w = fade_weight(np.arange(n0, n0 + n) - self._fade_start, self._fade_len)
            y = w * y + (1 - w) * self._old.samples(n0, n)
            if n0 + n - self._fade_start > self._fade_len:
                self._old = None
        return y

    def next_block(self) -> tuple[int, np.ndarray] | None:
        """The next block ``(first_sample, y_d)``, or None when ``duration_s`` is reached."""
        if self.done:
            return None
        first = self.next_sample
        y = self._samples(first, self.block)
        self.next_sample += self.block
        self.blocks_sent += 1
        return first, y

    # ---------------------------------------------------------------- pacing
    def start(self, now: float) -> None:
        """Start the real-time schedule: the block at ``next_sample`` is due now minus the lead."""
        self.t0, self.s0 = float(now), self.next_sample

    def due_realtime(self, now: float) -> tuple[int, int]:
        """``(blocks due, samples skipped)`` at ``now``; skipping happens here, the blocks are yours to send."""
        lead = self.params["lead_s"]
        due_end = self.s0 + int(math.floor((now - self.t0 + lead) * self.fs / self.block) + 1) * self.block
        behind = due_end - self.next_sample
        skipped = 0
        if behind > (self.params["max_lag_s"] + lead) * self.fs + self.block:
            # Stalled: the past would only be dropped as late downstream. Resume with the block due now.
            target = self.s0 + int(math.floor((now - self.t0) * self.fs / self.block)) * self.block
            if target > self.next_sample:
                skipped = target - self.next_sample
                self.next_sample = target
                self.skipped_samples += skipped
                behind = due_end - self.next_sample
        return max(0, behind // self.block), skipped

    def on_measured(self, first_sample: int, n_samples: int) -> bool:
        """Credit from a measured block; False (ignored, counted) if it lies outside what was sent."""
        end = int(first_sample) + int(n_samples)
        if not (self.first_sample < end <= self.next_sample) or first_sample < self.first_sample:
            self.measured_ignored += 1
            return False
        self.measured_end = end if self.measured_end is None else max(self.measured_end, end)
        return True

    def due_batch(self) -> int:
        """Blocks that may be sent now under batch flow control."""
        ahead_max = self.params["max_blocks_ahead"]
        if ahead_max <= 0:
            return 8
        done = self.first_sample if self.measured_end is None else self.measured_end
        ahead = (self.next_sample - done) // self.block
        return max(0, ahead_max - ahead)
