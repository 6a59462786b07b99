"""The stop ramp: a raised cosine from the last value sent to exactly 0, the end of every stop.

A stop (deactivate, SIGINT/SIGTERM, a dead upstream node, a DAQ fault) must not step the drive: a
step rings the tube's lightly damped 212 Hz mode (Table 1) with the tip on the sample. The ramp

    y[k] = y0 * (1 + cos(pi k / n)) / 2,    k = 1 .. n,

starts at the value last sent, ``y0``, with zero slope and ends at 0 with zero slope, so value and
first derivative are continuous at both ends when the drive was still. It lasts ``stop_ramp_s``
(default 50 ms, about ten resonance periods, so it excites the mode far below the sensor noise),
lengthened only where the slew limit needs more. Its largest step, |y0| sin(pi / (2 n)), is
then at most the slew limit per sample.

When the drive was moving, the ramp still starts flat: its slope steps from the drive's last slope
to 0, as it would if the drive had held its last value. It never continues the motion: that would
carry the drive beyond its last value (at a 100 Hz triangle, by hundreds of volts within 50 ms), and
the ramp stays between ``y0`` and 0, inside every limit the drive respected. What the tube was doing
at the stop then rings down with the mode's own time constant, as after any stop.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["raised_cosine_to_zero", "stop_ramp_samples"]


def stop_ramp_samples(start_peak: float, wanted_samples: int, max_step: float = math.inf) -> int:
    """Samples of the stop ramp: ``wanted_samples``, more if the slew limit needs them.

    Parameters
    ----------
    start_peak : float
        Largest |value| the ramp starts from (over every axis it ramps together) [output unit].
    wanted_samples : int
        Wanted ramp length [samples]: ``round(stop_ramp_s * sample_rate_hz)``.
    max_step : float
        Largest change per sample the output may make (the slew limit per sample) [output unit], > 0.

    Returns
    -------
    int
        n >= max(1, wanted_samples) such that |start_peak| sin(pi / (2 n)) <= max_step.

    """
    n = max(1, int(wanted_samples))
    peak = abs(float(start_peak))
    if peak > max_step > 0:
        # The sampled cosine's largest step is peak * sin(pi / (2 n)); keep it within the slew limit.
        n = max(n, math.ceil(math.pi / (2.0 * math.asin(max_step / peak))))
        while peak * math.sin(math.pi / (2 * n)) > max_step:  # rounding at the boundary
            n += 1
    return n


def raised_cosine_to_zero(start, n_samples: int, first: int = 1, count: int | None = None) -> np.ndarray:
    """Samples ``first .. first + count - 1`` of the raised cosine from ``start`` to 0 over ``n_samples``.

    Parameters
    ----------
    start : float or array_like, shape (n_axes,)
        Value(s) last sent, sample 0 of the ramp (not part of the result).
    n_samples : int
        Ramp length n >= 1: sample n is exactly 0.
    first : int
        First sample to return (1 = the sample after ``start``); a long ramp comes in pieces.
    count : int, optional
        Samples to return (default: through sample n). Samples past n are 0.

    Returns
    -------
    ndarray, shape (count,) for a scalar start, else (n_axes, count)

    """
    n = int(n_samples)
    if n < 1:
        raise ValueError(f"n_samples must be >= 1, got {n_samples}")
    first = int(first)
    count = n - first + 1 if count is None else int(count)
    k = np.arange(first, first + max(count, 0), dtype=float)
    shape = 0.5 * (1.0 + np.cos(np.pi * np.minimum(k, n) / n))
    shape[k >= n] = 0.0  # exactly 0 (cos(pi) + 1 may not round to 0 for every n)
    start_arr = np.asarray(start, dtype=float)
    # + 0.0 turns the -0.0 of a negative start into 0.0.
    if start_arr.ndim == 0:
        return float(start_arr) * shape + 0.0
    return start_arr.reshape(-1, 1) * shape[None, :] + 0.0
