"""Tracking-error and hysteresis-width statistics of whole-period windows of aligned arrays.

Metrics follow the paper: RMS error in % of the operating range (Table 3) and the
hysteresis width, i.e. the output deviation between the rising and falling branches
at zero (mid-range) desired position (Figs. 4/5; :mod:`piezo_bringup.crossings`).

Samples are aligned by their index on the shared sample clock, never by arrival
time.  Missing samples (NaN, or never received) are excluded and counted, never
interpolated.  Windows are whole periods of the trajectory, aligned to
``phase_origin_sample``: window ``k`` covers indices
``[grid_start + k*W, grid_start + (k+1)*W)`` with
``grid_start = phase_origin_sample + ceil(discard_samples / period) * period``.
The streaming form, for blocks as they arrive, is :class:`piezo_bringup.aligner.TrackingAligner`.

Hysteresis sign convention: ``hysteresis_signed_um = mean(falling) - mean(rising)``
of the measured output where the desired signal crosses ``offset_um``; positive for
an output lagging the input (counter-clockwise loop, the usual piezo case).  The
``hysteresis_width_*`` fields are its absolute value.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from piezo_bringup.crossings import branch_crossings, crossing_fit_half_width

# branch_crossings and crossing_fit_half_width were defined here before the split: still importable.
__all__ = [
    "TrackingStats",
    "branch_crossings",
    "crossing_fit_half_width",
    "hysteresis_width",
    "tracking_stats",
    "tracking_windows",
    "window_grid",
    "window_stats",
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


def window_stats(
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


def window_grid(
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
    start, length, periods = window_grid(period_samples, window_periods, window_samples, phase_origin_sample,
                                         discard_samples)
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
        out.append(window_stats(s, wd, wm, back, range_um, offset_um, periods, fit_half_width))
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
    start, _, _ = window_grid(unit, 1, None, phase_origin_sample, discard_samples)
    lo = max(first_sample, start)
    s = start + -(-(lo - start) // unit) * unit  # first period boundary inside the data
    n_periods = (first_sample + len(d) - s) // unit
    if n_periods <= 0:
        raise ValueError("no whole period of data after the transient")
    i = s - first_sample
    back = (d[i - 1], m[i - 1]) if i >= 1 and s - 1 >= start else (math.nan, math.nan)
    return window_stats(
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
