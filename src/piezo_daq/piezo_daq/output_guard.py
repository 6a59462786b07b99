"""What may reach the AO: blocks clipped to the output range, and the ramp to zero that ends every run.

Pure (numpy only); the I/O thread (:class:`piezo_daq.engine.StreamEngine`) calls both.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["clip_block", "ramp_to_zero"]


def clip_block(block: np.ndarray, range_v: float) -> tuple[np.ndarray, np.ndarray]:
    """Clip ``(n_axes, n)`` volts to +-range; returns (clipped, per-axis count of clipped samples)."""
    over = np.abs(block) > range_v
    counts = over.sum(axis=1)
    if counts.any():
        block = np.clip(block, -range_v, range_v)
    return block, counts


def ramp_to_zero(start_v: np.ndarray, step_v: float, block: int) -> np.ndarray:
    """Linear ramps from ``start_v`` (per axis) to exactly 0, at most ``step_v`` per sample, in whole blocks.

    All axes take the same number of samples (the largest needs them), then zeros to the block's end;
    at least one block, so that even an output at rest is confirmed at 0.
    """
    start = np.asarray(start_v, dtype=float).reshape(-1, 1)
    peak = float(np.max(np.abs(start))) if start.size else 0.0
    n = max(1, math.ceil(peak / step_v)) if step_v > 0 else 1
    total = block * max(1, math.ceil(n / block))
    k = np.arange(1, total + 1, dtype=float)
    return start * np.clip(1.0 - k / n, 0.0, 1.0)[None, :]
