"""Hold the last finite value through NaN and Inf: what a DAQ does with a sample it cannot write."""

from __future__ import annotations

import numpy as np

__all__ = ["hold_last_finite"]


def hold_last_finite(block, last_finite: float = 0.0) -> tuple[np.ndarray, int, float]:
    """Replace every non-finite sample by the last finite one before it.

    Parameters
    ----------
    block : array_like
        Samples of one block.
    last_finite : float
        The last finite sample before this block (held through a non-finite head).

    Returns
    -------
    samples : ndarray
        A finite copy (or the input itself when nothing was replaced).
    replaced : int
        How many samples were replaced.
    last_finite : float
        The last finite sample after this block, for the next call.

    """
    x = np.asarray(block, dtype=float)
    if x.ndim != 1:
        raise ValueError(f"block must be one-dimensional, got shape {x.shape}")
    finite = np.isfinite(x)
    replaced = int(x.size - np.count_nonzero(finite))
    if replaced:
        idx = np.maximum.accumulate(np.where(finite, np.arange(x.size), -1))
        x = np.where(idx >= 0, x[np.maximum(idx, 0)], float(last_finite))
    return x, replaced, float(x[-1]) if x.size else float(last_finite)
