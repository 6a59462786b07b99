"""One raised-cosine cross-fade, used wherever a stream moves from one signal to another.

Run-time changes (a new trajectory, a re-tuned inverse, a learned wave table) take effect at a
block boundary and fade over L samples with the weight

    w[k] = (1 - cos(pi (k + 1) / (L + 1))) / 2,   0 <= k < L,

0 before the fade and 1 after it: the L samples of the fade lie strictly between the old and the
new signal, and the step a fade adds to one sample is at most |new - old| sin(pi / (2 (L + 1))).
"""

from __future__ import annotations

import numpy as np

__all__ = ["crossfade", "fade_weight"]


def fade_weight(k, length: int) -> np.ndarray:
    """Weight of the new signal at fade positions ``k`` (sample index minus the fade's start)."""
    length = int(length)
    if length < 1:
        raise ValueError("a fade needs length >= 1")
    k = np.asarray(k)
    return 0.5 * (1.0 - np.cos(np.pi * np.clip(k + 1, 0, length + 1) / (length + 1)))


def crossfade(old_block, new_block, fade_position: int = 0, fade_length: int | None = None) -> np.ndarray:
    """(1 - w) old + w new over one block; ``fade_position`` is this block's first sample within the fade.

    A fade spans ``fade_length`` samples (default: this block), so it can cover several blocks.
    """
    old = np.asarray(old_block, dtype=float)
    new = np.asarray(new_block, dtype=float)
    if old.shape != new.shape:
        raise ValueError(f"old and new blocks differ in shape: {old.shape} vs {new.shape}")
    length = len(old) if fade_length is None else int(fade_length)
    w = fade_weight(np.arange(len(old)) + int(fade_position), length)
    return (1 - w) * old + w * new
