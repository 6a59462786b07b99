"""Stateful block filtering: a stream of blocks gives the one-shot result, bit for bit."""

from __future__ import annotations

import functools

import numpy as np
import scipy.signal

__all__ = ["BlockFilter"]


@functools.cache
def _sosfilt_kernel():
    """The compiled ``_sosfilt`` of scipy (what ``sosfilt`` runs after its checks), or None if it changed.

    ``sosfilt`` spends ~55 us per call on argument checks and axis moves around a kernel that takes
    6 us for 256 samples; a block filter calls it with the same validated arguments every block.
    The kernel is private to scipy, so it is used only if it exists and gives ``sosfilt``'s output
    and state bit for bit on a probe; otherwise every call goes through ``sosfilt``.
    """
    try:
        from scipy.signal._sosfilt import _sosfilt
    except ImportError:
        return None
    sos = np.array([[0.2, 0.3, 0.1, 1.0, -0.5, 0.25], [1.0, -0.4, 0.2, 1.0, 0.1, 0.3]])
    x = np.sin(np.arange(64.0))
    zi = np.array([[0.1, -0.2], [0.3, 0.05]])
    try:
        want_y, want_zi = scipy.signal.sosfilt(sos, x, zi=zi)
        y, z = x.reshape(1, -1).copy(), zi.reshape(1, 2, 2).copy()
        _sosfilt(sos, y, z)
    except (TypeError, ValueError):
        return None
    same = np.array_equal(y[0], want_y) and np.array_equal(z[0], want_zi)
    return _sosfilt if same else None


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
    ``sosfilt(sos, np.concatenate(blocks), zi=...)`` to the last bit. Each block runs scipy's
    compiled kernel directly where it is available (:func:`_sosfilt_kernel`): the same arithmetic
    without sosfilt's per-call checks.

    """

    def __init__(self, sos, initial_input: float = 0.0):
        self.sos = np.atleast_2d(np.asarray(sos, dtype=float))
        if self.sos.ndim != 2 or self.sos.shape[1] != 6:
            raise ValueError("sos must have shape (n_sections, 6)")
        self._sos_c = np.ascontiguousarray(self.sos)
        self._kernel = _sosfilt_kernel()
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
        x = np.asarray(block, dtype=float)
        if self._kernel is None or x.ndim != 1:
            y, self.zi = scipy.signal.sosfilt(self.sos, x, zi=self.zi)
            return y
        # What sosfilt does for a 1-D float block: filter a C-ordered copy and a copy of the state in place.
        y = np.array(x, dtype=float, order="C").reshape(1, -1)
        zi = np.array(self.zi, dtype=float, order="C").reshape(1, len(self._sos_c), 2)
        self._kernel(self._sos_c, y, zi)
        self.zi = zi[0]
        return y[0]

    def dc_gain(self) -> float:
        """Gain at z = 1."""
        b = self.sos[:, :3].sum(axis=1)
        a = self.sos[:, 3:].sum(axis=1)
        return float(np.prod(b / a))
