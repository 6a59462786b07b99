"""Where the desired signal crosses a level, and the measured output there on each branch.

These crossings are the data of the hysteresis width (Figs. 4/5): the output deviation between the
rising and falling branches at mid-range desired position. Sign convention:
``hysteresis_signed_um = mean(falling) - mean(rising)``, positive for an output lagging the input
(counter-clockwise loop, the usual piezo case). A crossing between samples ``i`` and ``i+1``
belongs to the window holding ``i+1``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["branch_crossings", "crossing_fit_half_width"]


def crossing_fit_half_width(period_samples: int | None, cycles_per_period: int = 1) -> int:
    """Neighbourhood for the width fit: 1/16 of a cycle, at most 32 samples (0.5 ms at 63 kS/s).

    Near a zero crossing the filtered triangle is straight for about a quarter cycle on
    each side, so 1/16 of a cycle adds no curvature bias while averaging the noise. A period
    that is a whole-sample repeat of ``cycles_per_period`` cycles (fs / f not an integer) is
    divided by that count first: the fit must not reach past the straight part of one cycle.
    """
    if not period_samples:
        return 1
    return int(max(1, min(32, period_samples // (16 * max(1, int(cycles_per_period))))))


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
