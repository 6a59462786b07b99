"""Streaming alignment of desired and measured blocks into whole-period windows (:class:`TrackingAligner`).

Blocks are placed by sample index on the shared clock, whatever their arrival order; each
completed window gives the same :class:`~piezo_bringup.tracking.TrackingStats` as
:func:`~piezo_bringup.tracking.tracking_windows` computes offline.
"""

from __future__ import annotations

import math

import numpy as np

from piezo_bringup.tracking import TrackingStats, window_grid, window_stats

__all__ = ["TrackingAligner"]


class _Window:
    """Buffers of one pending window; NaN = not (yet) received."""

    __slots__ = ("desired", "measured", "received")

    def __init__(self, length: int) -> None:
        self.desired = np.full(length, np.nan)
        self.measured = np.full(length, np.nan)
        self.received = [0, 0]  # samples received per stream (duplicates count again)


class TrackingAligner:
    """Streaming aligner of desired and measured Waveform blocks.

    Blocks may arrive in any order and interleaving; they are placed by sample index.
    Window ``k`` is emitted, in order, once both streams have fully delivered it, or
    once both streams have reached ``max_lag_samples`` past its end, or when more than
    ``max_pending_windows`` windows are buffered (bounded memory: a dead stream is
    then reported as missing samples rather than stalling).  Samples arriving for an
    already emitted window are dropped and counted in :attr:`late_samples`.

    Parameters
    ----------
    period_samples, window_periods, window_samples, range_um, offset_um, phase_origin_sample, discard_samples
        As in :func:`tracking_windows`.
    max_lag_samples
        Reorder tolerance; default one window.
    max_pending_windows
        Memory bound; must exceed how far (in windows) one stream may lead the other.
    max_empty_windows
        Longer runs of windows without any data (e.g. a sample-clock jump) are skipped
        silently and counted in :attr:`skipped_windows` instead of reported as missing.

    Attributes
    ----------
    late_samples : int
    skipped_windows : int

    """

    DESIRED, MEASURED = 0, 1

    def __init__(
        self,
        period_samples: int | None,
        *,
        window_periods: int = 1,
        window_samples: int | None = None,
        range_um: float = 4.0,
        offset_um: float = 0.0,
        phase_origin_sample: int = 0,
        discard_samples: int = 0,
        max_lag_samples: int | None = None,
        max_pending_windows: int = 64,
        max_empty_windows: int = 1000,
        fit_half_width: int = 1,
    ) -> None:
        self.fit_half_width = int(fit_half_width)
        self._start, self._length, self._periods = window_grid(
            period_samples, window_periods, window_samples, phase_origin_sample, discard_samples
        )
        self.range_um = float(range_um)
        self.offset_um = float(offset_um)
        self.max_lag_samples = self._length if max_lag_samples is None else int(max_lag_samples)
        self.max_pending_windows = int(max_pending_windows)
        self.max_empty_windows = int(max_empty_windows)
        self._pending: dict[int, _Window] = {}
        self._next: int | None = None  # lowest window index not yet emitted
        self._high = [-(2**62), -(2**62)]  # one past the highest index received per stream
        self._lookback: tuple[int, float, float] | None = None  # (window k, d, m) at end of window k-1
        self._emitted = False
        self.late_samples = 0
        self.skipped_windows = 0

    @property
    def window_length_samples(self) -> int:
        """Window length W in samples."""
        return self._length

    def add_desired(self, first_sample: int, samples: np.ndarray) -> list[TrackingStats]:
        """Add a desired-position block (um); return windows completed by it."""
        return self._add(self.DESIRED, first_sample, samples)

    def add_measured(self, first_sample: int, samples: np.ndarray) -> list[TrackingStats]:
        """Add a measured-position block (um); return windows completed by it."""
        return self._add(self.MEASURED, first_sample, samples)

    def _add(self, stream: int, first_sample: int, samples: np.ndarray) -> list[TrackingStats]:
        data = np.asarray(samples, dtype=np.float64).ravel()
        first, end = int(first_sample), int(first_sample) + len(data)
        if end <= self._start or not len(data):
            return []
        if first < self._start:  # before phase origin + transient: not part of any window
            data, first = data[self._start - first :], self._start
        self._high[stream] = max(self._high[stream], end)
        k0 = (first - self._start) // self._length
        k1 = (end - 1 - self._start) // self._length
        if self._next is None or (not self._emitted and k0 < self._next):
            self._next = k0  # nothing emitted yet, so an earlier block arriving late still counts
        for k in range(k0, k1 + 1):
            s = self._start + k * self._length
            a, b = max(first, s), min(end, s + self._length)
            if k < self._next:
                self.late_samples += b - a
                continue
            win = self._pending.get(k)
            if win is None:
                win = self._pending[k] = _Window(self._length)
            buf = win.desired if stream == self.DESIRED else win.measured
            buf[a - s : b - s] = data[a - first : b - first]
            win.received[stream] += b - a
        return self._emit_ready()

    def _ready(self, k: int) -> bool:
        win = self._pending.get(k)
        if win is not None and min(win.received) >= self._length:
            return True
        end = self._start + (k + 1) * self._length
        return min(self._high) >= end + self.max_lag_samples or len(self._pending) > self.max_pending_windows

    def _emit_ready(self, flush: bool = False) -> list[TrackingStats]:
        out: list[TrackingStats] = []
        while self._pending and self._next is not None and (flush or self._ready(self._next)):
            k = self._next
            if k not in self._pending:
                # Skip a long run of empty windows only up to a window both streams reached: a
                # lone block far ahead on one stream must not drag the grid away from the other.
                both = [j for j, w in self._pending.items() if min(w.received) > 0]
                nxt = min(both) if both else None
                if nxt is not None and nxt - k > self.max_empty_windows:
                    self.skipped_windows += nxt - k
                    self._next, self._lookback = nxt, None
                    continue
            out.append(self._emit(k))
        return out

    def _emit(self, k: int) -> TrackingStats:
        win = self._pending.pop(k, None)
        s = self._start + k * self._length
        if win is None:  # a window no block reached: all missing, computed without buffers
            d = m = np.full(self._length, np.nan)
        else:
            d, m = win.desired, win.measured
        back = (
            (self._lookback[1], self._lookback[2])
            if self._lookback and self._lookback[0] == k
            else (math.nan, math.nan)
        )
        stats = window_stats(s, d, m, back, self.range_um, self.offset_um, self._periods, self.fit_half_width)
        self._lookback = (k + 1, float(d[-1]), float(m[-1]))
        self._next = k + 1
        self._emitted = True
        return stats

    def flush(self) -> list[TrackingStats]:
        """Emit all pending windows (a trailing partial window reports its missing samples)."""
        return self._emit_ready(flush=True)

    def flush_before(self, end_sample: int) -> list[TrackingStats]:
        """Emit the pending windows that end at or before ``end_sample``; drop those that cross it.

        Used when the trajectory changes at ``end_sample``: windows of the old trajectory that reach
        into the new one are not statistics of either.
        """
        last = (int(end_sample) - self._start) // self._length   # windows k < last end before end_sample
        for k in [k for k in self._pending if k >= last]:
            del self._pending[k]
        out = []
        while self._pending and self._next is not None and self._next < last:
            out.append(self._emit(self._next))
        return out
