"""Stateful block filtering: a stream of blocks gives the one-shot result, bit for bit."""

from __future__ import annotations

import numpy as np
import scipy.signal

__all__ = ["BlockFilter"]


class BlockFilter:
    """Second-order-section IIR filter that carries its state (scipy's ``zi``) across blocks.

    Parameters
    ----------
    sos : array_like, shape (n_sections, 6)
        Filter in ``scipy.signal.sosfilt`` form.
    initial_input : float
        The filter starts in the steady state for this constant input (0 by default),
        so a stream that starts at rest produces no start-up transient.

    Notes
    -----
    ``sosfilt`` with ``zi`` is exactly the same recursion whether the signal comes
    in one call or many, so ``np.concatenate([f.process(b) for b in blocks])`` equals
    ``sosfilt(sos, np.concatenate(blocks), zi=...)`` to the last bit.

    """

    def __init__(self, sos, initial_input: float = 0.0):
        self.sos = np.atleast_2d(np.asarray(sos, dtype=float))
        if self.sos.ndim != 2 or self.sos.shape[1] != 6:
            raise ValueError("sos must have shape (n_sections, 6)")
        self._zi_unit = scipy.signal.sosfilt_zi(self.sos) if self._is_stable() else np.zeros((len(self.sos), 2))
        self.reset(initial_input)

    def _is_stable(self) -> bool:
        poles = np.concatenate([np.roots(s[3:]) for s in self.sos if np.any(s[4:] != 0)] or [np.zeros(0)])
        return bool(np.all(np.abs(poles) < 1.0))

    def reset(self, initial_input: float = 0.0) -> None:
        """Put the filter in the steady state of a constant ``initial_input``."""
        self.zi = self._zi_unit * float(initial_input)

    def process(self, block) -> np.ndarray:
        """Filter one block; the state carries over to the next call."""
        y, self.zi = scipy.signal.sosfilt(self.sos, np.asarray(block, dtype=float), zi=self.zi)
        return y

    def dc_gain(self) -> float:
        """Gain at z = 1."""
        b = self.sos[:, :3].sum(axis=1)
        a = self.sos[:, 3:].sum(axis=1)
        return float(np.prod(b / a))
