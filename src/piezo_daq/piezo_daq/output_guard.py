"""What may reach the AO: blocks clipped to the output range, and the ramp to zero that ends every run.

Pure (numpy only); the I/O thread (:class:`piezo_daq.engine.StreamEngine`) calls both.
"""

from __future__ import annotations

import math

import numpy as np
from piezo_model.stop_ramp import raised_cosine_to_zero
from piezo_model.stop_ramp import stop_ramp_samples as _stop_ramp_samples

__all__ = ["clip_block", "ramp_to_zero"]


def clip_block(block: np.ndarray, range_v: float) -> tuple[np.ndarray, np.ndarray]:
    """Clip ``(n_axes, n)`` volts to +-range; returns (clipped, per-axis count of clipped samples)."""
    over = np.abs(block) > range_v
    counts = over.sum(axis=1)
    if counts.any():
        block = np.clip(block, -range_v, range_v)
    return block, counts


def ramp_to_zero(start_v: np.ndarray, step_v: float, block: int, stop_ramp_samples: int = 1) -> np.ndarray:
    """Raised cosines from ``start_v`` (per axis) to exactly 0 (:mod:`piezo_model.stop_ramp`), in whole blocks.

    All axes take the same ``stop_ramp_samples`` samples, more if the largest start needs them to keep
    every step within ``step_v``; then zeros to the block's end. At least one block, so that even an
    output at rest is confirmed at 0.
    """
    start = np.asarray(start_v, dtype=float).reshape(-1)
    peak = float(np.max(np.abs(start))) if start.size else 0.0
    n = _stop_ramp_samples(peak, stop_ramp_samples, step_v if step_v > 0 else math.inf)
    total = block * max(1, math.ceil(n / block))
    return raised_cosine_to_zero(start, n, count=total)
