"""Tracking-error and hysteresis-width statistics, streaming and offline.

Metrics follow the paper: RMS error in % of the operating range (Table 3) and the
hysteresis width, i.e. the output deviation between the rising and falling branches
at zero (mid-range) desired position (Figs. 4/5).

Samples are aligned by their index on the shared sample clock, never by arrival
time.  Missing samples (NaN, or never received) are excluded and counted, never
interpolated.  Windows are whole periods of the trajectory, aligned to
``phase_origin_sample``: window ``k`` covers indices
``[grid_start + k*W, grid_start + (k+1)*W)`` with
``grid_start = phase_origin_sample + ceil(discard_samples / period) * period``.

Hysteresis sign convention: ``hysteresis_signed_um = mean(falling) - mean(rising)``
of the measured output where the desired signal crosses ``offset_um``; positive for
an output lagging the input (counter-clockwise loop, the usual piezo case).  The
``hysteresis_width_*`` fields are its absolute value.  A crossing between samples
``i`` and ``i+1`` belongs to the window holding ``i+1``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

__all__ = [
    "TrackingAligner",
    "TrackingStats",
    "branch_crossings",
    "crossing_fit_half_width",
    "hysteresis_width",
    "tracking_stats",
    "tracking_windows",
]


@dataclass(frozen=True)
class TrackingStats:
    """Statistics of one window.

    Attributes
    ----------
    first_sample : int
        Sample index of the window start.
    window_samples : int
        Window length in samples (compared + missing).
    samples_compared : int
        Samples where both desired and measured were present.
    samples_missing : int
        Samples where either stream lacked the value.
    rms_error_um, max_error_um : float
        RMS and max absolute of ``measured - desired``; NaN if nothing compared.
    rms_error_percent, max_error_percent : float
        The same in % of ``range_um``.
    hysteresis_width_um, hysteresis_width_percent : float
        ``abs(hysteresis_signed_um)``; NaN if a branch had no crossing.
    hysteresis_signed_um : float
        ``mean(falling) - mean(rising)`` output at the mid-range crossings.
    rising_crossings, falling_crossings : int
        Crossings used per branch.
    periods : int
        Whole periods in the window (0 if aperiodic).
    range_um : float
        Operating range the percentages refer to.

    """

    first_sample: int
    window_samples: int
    samples_compared: int
    samples_missing: int
    rms_error_um: float
    max_error_um: float
    rms_error_percent: float
    max_error_percent: float
    hysteresis_width_um: float
    hysteresis_width_percent: float
    hysteresis_signed_um: float
    rising_crossings: int
    falling_crossings: int
    periods: int
    range_um: float

    def as_dict(self) -> dict[str, float | int]:
        """Field name -> value, e.g. for filling a TrackingReport message."""
        return asdict(self)


def crossing_fit_half_width(period_samples: int | None) -> int:
    """Neighbourhood for the width fit: 1/16 of a period, at most 32 samples (0.5 ms at 63 kS/s).

    Near a zero crossing the filtered triangle is straight for about a quarter period on
    each side, so 1/16 of a period adds no curvature bias while averaging the noise.
    """
    if not period_samples:
        return 1
    return int(max(1, min(32, period_samples // 16)))


def branch_crossings(
    desired: np.ndarray, measured: np.ndarray, offset_um: float = 0.0, fit_half_width: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Measured output where the desired signal crosses ``offset_um``.

    Parameters
    ----------
    desired, measured
        Aligned float arrays (um); NaN marks missing samples.
    offset_um
        Crossing level (mid-range of the trajectory).
    fit_half_width
        Samples on each side of a crossing used to fit straight lines to desired and
        measured (least squares over up to ``2 * fit_half_width`` finite samples inside
        the arrays); the crossing is where the desired line meets ``offset_um``. Averaging
        over the neighbourhood keeps sensor noise out of the width (a two-sample
        interpolation carries the full noise of two samples). 1 gives plain interpolation.

    Returns
    -------
    rising, falling : numpy.ndarray
        Measured values at each rising / falling crossing.
        Pairs with any missing sample are skipped.

    """
    d0, d1 = desired[:-1], desired[1:]
    m0, m1 = measured[:-1], measured[1:]
    ok = np.isfinite(d0) & np.isfinite(d1) & np.isfinite(m0) & np.isfinite(m1)
    # Half-open tests so a sample exactly at offset yields one crossing, not two.
    rising = ok & (d0 <= offset_um) & (d1 > offset_um)
    falling = ok & (d0 >= offset_um) & (d1 < offset_um)
    k = max(1, int(fit_half_width))
    n = len(desired)

    def at(indices: np.ndarray) -> np.ndarray:
        out = np.empty(len(indices))
        for j, i in enumerate(indices):
            lo, hi = max(0, i - k + 1), min(n, i + k + 1)
            t = np.arange(lo, hi, dtype=float) - i
            dd, mm = desired[lo:hi], measured[lo:hi]
            good = np.isfinite(dd) & np.isfinite(mm)
            t, dd, mm = t[good], dd[good], mm[good]
            tc = t - t.mean()
            den = float(np.dot(tc, tc))
            b_d = float(np.dot(tc, dd - dd.mean())) / den
            b_m = float(np.dot(tc, mm - mm.mean())) / den
            t_star = t.mean() + (offset_um - dd.mean()) / b_d
            out[j] = mm.mean() + b_m * (t_star - t.mean())
        return out

    return at(np.flatnonzero(rising)), at(np.flatnonzero(falling))


def _window_stats(
    first_sample: int,
    desired: np.ndarray,
    measured: np.ndarray,
    lookback: tuple[float, float],
    range_um: float,
    offset_um: float,
    periods: int,
    fit_half_width: int = 1,
) -> TrackingStats:
    """Stats of one window; ``lookback`` is (desired, measured) at ``first_sample - 1`` or NaNs."""
    n = len(desired)
    err = measured - desired
    valid = np.isfinite(err)
    compared = int(np.count_nonzero(valid))
    if compared:
        e = err[valid]
        rms_um = float(np.sqrt(np.mean(e * e)))
        max_um = float(np.max(np.abs(e)))
    else:
        rms_um = max_um = math.nan
    rising, falling = branch_crossings(
        np.concatenate(([lookback[0]], desired)), np.concatenate(([lookback[1]], measured)), offset_um,
        fit_half_width,
    )
    signed = float(np.mean(falling) - np.mean(rising)) if len(rising) and len(falling) else math.nan
    scale = 100.0 / range_um
    return TrackingStats(
        first_sample=int(first_sample),
        window_samples=n,
        samples_compared=compared,
        samples_missing=n - compared,
        rms_error_um=rms_um,
        max_error_um=max_um,
        rms_error_percent=rms_um * scale,
        max_error_percent=max_um * scale,
        hysteresis_width_um=abs(signed),
        hysteresis_width_percent=abs(signed) * scale,
        hysteresis_signed_um=signed,
        rising_crossings=len(rising),
        falling_crossings=len(falling),
        periods=periods,
        range_um=float(range_um),
    )


def _grid(
    period_samples: int | None,
    window_periods: int,
    window_samples: int | None,
    phase_origin_sample: int,
    discard_samples: int,
) -> tuple[int, int, int]:
    """Return ``(grid_start, window_len, periods_per_window)``."""
    if period_samples is not None:
        if period_samples <= 0 or window_periods <= 0:
            raise ValueError("period_samples and window_periods must be positive")
        unit, length, periods = period_samples, period_samples * window_periods, window_periods
    else:
        if window_samples is None or window_samples <= 0:
            raise ValueError("aperiodic tracking needs a positive window_samples")
        unit, length, periods = 1, window_samples, 0
    # Skip the transient, but start on a period boundary so windows stay whole periods.
    start = phase_origin_sample + -(-max(discard_samples, 0) // unit) * unit
    return start, length, periods


def _as_pair(desired: np.ndarray, measured: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = np.asarray(desired, dtype=np.float64)
    m = np.asarray(measured, dtype=np.float64)
    if d.shape != m.shape or d.ndim != 1:
        raise ValueError(f"desired and measured must be aligned 1-D arrays, got {d.shape} and {m.shape}")
    return d, m


def tracking_windows(
    desired: np.ndarray,
    measured: np.ndarray,
    period_samples: int | None,
    range_um: float = 4.0,
    *,
    window_periods: int = 1,
    window_samples: int | None = None,
    first_sample: int = 0,
    offset_um: float = 0.0,
    phase_origin_sample: int = 0,
    discard_samples: int = 0,
    fit_half_width: int = 1,
) -> list[TrackingStats]:
    """Per-window stats of aligned arrays, exactly as :class:`TrackingAligner` emits them.

    Every grid window overlapping ``[first_sample, first_sample + len)`` is reported;
    samples of a window outside that span count as missing (the streaming aligner
    reports a trailing partial window on :meth:`TrackingAligner.flush` the same way).

    Parameters
    ----------
    desired, measured
        Aligned arrays (um), ``desired[0]`` at sample index ``first_sample``.
    period_samples
        Trajectory period in samples; None for aperiodic windows of ``window_samples``.
    range_um
        Operating range for the percentages (4.0 = +/-2 um).
    window_periods
        Whole periods per window.
    window_samples
        Window length if aperiodic.
    first_sample
        Sample index of the first array element.
    offset_um
        Mid-range level for the hysteresis crossings.
    phase_origin_sample
        Index where the trajectory's period 0 starts.
    discard_samples
        Transient after ``phase_origin_sample`` excluded (rounded up to whole periods).

    fit_half_width
        Samples each side of a zero crossing fitted for the hysteresis width
        (:func:`branch_crossings`; 1 = two-sample interpolation).

    Returns
    -------
    list[TrackingStats]

    """
    d, m = _as_pair(desired, measured)
    start, length, periods = _grid(period_samples, window_periods, window_samples, phase_origin_sample, discard_samples)
    end = first_sample + len(d)
    lo = max(first_sample, start)
    if lo >= end:
        return []
    out = []
    for k in range((lo - start) // length, (end - 1 - start) // length + 1):
        s = start + k * length
        idx = np.arange(s, s + length) - first_sample
        inside = (idx >= 0) & (idx < len(d)) & (idx + first_sample >= start)
        wd = np.full(length, np.nan)
        wm = np.full(length, np.nan)
        wd[inside], wm[inside] = d[idx[inside]], m[idx[inside]]
        j = s - 1 - first_sample
        back = (d[j], m[j]) if s - 1 >= start and 0 <= j < len(d) else (math.nan, math.nan)
        out.append(_window_stats(s, wd, wm, back, range_um, offset_um, periods, fit_half_width))
    return out


def tracking_stats(
    desired: np.ndarray,
    measured: np.ndarray,
    period_samples: int | None,
    range_um: float = 4.0,
    *,
    first_sample: int = 0,
    offset_um: float = 0.0,
    phase_origin_sample: int = 0,
    discard_samples: int = 0,
    fit_half_width: int = 1,
) -> TrackingStats:
    """One set of stats over all whole periods of aligned arrays (offline analysis).

    Parameters
    ----------
    desired, measured, period_samples, range_um, first_sample, offset_um, phase_origin_sample, discard_samples
        As in :func:`tracking_windows`; with ``period_samples=None`` the whole span
        after the transient is used.
    fit_half_width
        Neighbourhood of each zero crossing used for the hysteresis width
        (:func:`branch_crossings`); > 1 averages sensor noise out.

    Returns
    -------
    TrackingStats
        ``first_sample`` is the start of the first whole period used.

    Raises
    ------
    ValueError
        If the data holds no whole period after the transient.

    """
    d, m = _as_pair(desired, measured)
    unit = period_samples if period_samples is not None else 1
    start, _, _ = _grid(unit, 1, None, phase_origin_sample, discard_samples)
    lo = max(first_sample, start)
    s = start + -(-(lo - start) // unit) * unit  # first period boundary inside the data
    n_periods = (first_sample + len(d) - s) // unit
    if n_periods <= 0:
        raise ValueError("no whole period of data after the transient")
    i = s - first_sample
    back = (d[i - 1], m[i - 1]) if i >= 1 and s - 1 >= start else (math.nan, math.nan)
    return _window_stats(
        s,
        d[i : i + n_periods * unit],
        m[i : i + n_periods * unit],
        back,
        range_um,
        offset_um,
        n_periods if period_samples is not None else 0,
        fit_half_width,
    )


def hysteresis_width(
    desired: np.ndarray, measured: np.ndarray, period_samples: int | None = None, offset_um: float = 0.0
) -> float:
    """Hysteresis width (um) over the whole periods of aligned arrays starting at period phase 0.

    Parameters
    ----------
    desired, measured
        Aligned arrays (um); NaN marks missing samples.
    period_samples
        If given, only whole periods are used; None uses all samples.
    offset_um
        Mid-range level.

    Returns
    -------
    float
        ``abs(mean(falling) - mean(rising))``, NaN if a branch has no crossing.

    """
    return tracking_stats(desired, measured, period_samples, 1.0, offset_um=offset_um).hysteresis_width_um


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
        self._start, self._length, self._periods = _grid(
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
        stats = _window_stats(s, d, m, back, self.range_um, self.offset_um, self._periods, self.fit_half_width)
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
