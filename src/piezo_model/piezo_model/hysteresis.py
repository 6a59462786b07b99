"""Rate-independent Prandtl-Ishlinskii (PI) hysteresis.

The PI operator is a weighted superposition of play (backlash) operators,

    H[x](t) = a0 * x(t) + sum_i w_i * P_{r_i}[x](t),                        (PI)
    P_r[x](t_n) = max(x(t_n) - r, min(x(t_n) + r, P_r[x](t_{n-1}))),

with thresholds r_i >= 0, weights w_i >= 0 and linear weight a0 >= 0. It depends
only on the sequence of input values, never on time, so it is rate independent:
the loop of a 1 Hz and a 100 Hz signal of the same shape is the same.

Units and normalisation
-----------------------
Thresholds are given as *fractions* f_i of a reference amplitude X_ref
(``reference_amplitude``, in the input's unit, e.g. 133 V across the piezo or
2e-6 C of charge), so r_i = f_i * X_ref and f_i must lie in [0, 1). The weights
are rescaled so that the large-signal secant gain is one: a symmetric input
oscillation of amplitude X_ref gives an output that oscillates between -X_ref and
+X_ref (same unit as the input), i.e.

    a0 + sum_i w_i * (1 - f_i) = 1.                                         (norm)

Its width at zero input for that oscillation is then
2 * X_ref * sum_i w_i * min(f_i, 1 - f_i).

The per-sample loop is compiled with numba when it imports and otherwise runs as
the identical pure-Python function (same operations in the same order, so the
same numbers).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["NUMBA_AVAILABLE", "PrandtlIshlinskii", "play_kernel", "play_kernel_python"]


def play_kernel_python(x, thresholds, weights, linear_weight, state, out):
    """Run the PI recursion over ``x``, updating ``state`` (play outputs) in place.

    Parameters
    ----------
    x : ndarray, shape (n,)
        Input samples.
    thresholds, weights : ndarray, shape (m,)
        Absolute thresholds r_i (input units) and normalised weights w_i.
    linear_weight : float
        a0.
    state : ndarray, shape (m,)
        Play outputs P_{r_i} from the previous sample; overwritten.
    out : ndarray, shape (n,)
        Receives H[x].

    """
    m = thresholds.shape[0]
    for n in range(x.shape[0]):
        xn = x[n]
        acc = linear_weight * xn
        for i in range(m):
            y = state[i]
            lo = xn - thresholds[i]
            hi = xn + thresholds[i]
            # Clamp form of max(x - r, min(x + r, y)); identical because lo <= hi (r >= 0).
            if y < lo:
                y = lo
            elif y > hi:
                y = hi
            state[i] = y
            acc += weights[i] * y
        out[n] = acc


try:
    import numba

    play_kernel = numba.njit(cache=True)(play_kernel_python)
    NUMBA_AVAILABLE = True
except ImportError:  # pragma: no cover - exercised only where numba is missing
    play_kernel = play_kernel_python
    NUMBA_AVAILABLE = False


def _as_vector(values, what: str) -> np.ndarray:
    arr = np.atleast_1d(np.asarray(values, dtype=float))
    if arr.ndim != 1:
        raise ValueError(f"{what} must be a 1-D sequence, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be finite (no NaN or inf), got {arr.tolist()}")
    return arr


class PrandtlIshlinskii:
    """Prandtl-Ishlinskii hysteresis with state carried across blocks.

    Parameters
    ----------
    thresholds : array_like, shape (m,)
        Threshold fractions f_i in [0, 1) of ``reference_amplitude``; r_i = f_i * X_ref.
    weights : array_like, shape (m,)
        Relative play weights w_i >= 0 (rescaled together with ``linear_weight`` by (norm)).
    linear_weight : float
        Relative linear weight a0 >= 0.
    reference_amplitude : float
        X_ref > 0, the full-range amplitude the thresholds refer to, in ``unit``.
    unit : str
        Unit of the input (and output), for messages and configs only.
    normalize : bool
        Rescale a0 and w_i so that (norm) holds (default). With False they are used
        as given.

    Notes
    -----
    Processing a signal block by block gives the one-shot result bit for bit: the
    play outputs (``state``) are the only memory and they carry over exactly.

    """

    def __init__(self, thresholds, weights, linear_weight, reference_amplitude: float = 1.0, unit: str = "",
                 normalize: bool = True):
        f = _as_vector(thresholds, "thresholds")
        w = _as_vector(weights, "weights")
        a0 = float(linear_weight)
        x_ref = float(reference_amplitude)
        if f.shape != w.shape:
            raise ValueError(f"thresholds and weights must have the same length, got {f.size} and {w.size}")
        if np.any(f < 0) or np.any(f >= 1):
            raise ValueError(f"thresholds are fractions of reference_amplitude, must lie in [0, 1), got {f.tolist()}")
        if np.any(w < 0):
            raise ValueError(f"weights must be non-negative (else the loop turns the wrong way), got {w.tolist()}")
        if not math.isfinite(a0) or a0 < 0:
            raise ValueError(f"linear_weight must be finite and non-negative, got {linear_weight}")
        if not math.isfinite(x_ref) or x_ref <= 0:
            raise ValueError(f"reference_amplitude must be finite and positive, got {reference_amplitude}")
        secant = a0 + float(np.sum(w * (1.0 - f)))
        if secant <= 0:
            raise ValueError("linear_weight and weights are all zero: the operator has no gain")
        if normalize:
            w = w / secant
            a0 = a0 / secant
        self.threshold_fractions = f
        self.reference_amplitude = x_ref
        self.unit = str(unit)
        self.thresholds = f * x_ref  # r_i in input units
        self.weights = w
        self.linear_weight = a0
        self.state = np.zeros(f.size)

    @classmethod
    def from_config(cls, config: dict) -> PrandtlIshlinskii:
        """Build from a section of ``config/hysteresis.yaml``.

        The mapping has ``thresholds``, ``weights``, ``linear_weight``,
        ``reference_amplitude`` and optional ``unit`` and ``normalize``.
        """
        if not isinstance(config, dict):
            raise ValueError(f"PI config must be a mapping, got {type(config).__name__}")
        missing = [k for k in ("thresholds", "weights", "linear_weight", "reference_amplitude") if k not in config]
        if missing:
            raise ValueError(f"PI config is missing {missing}")
        return cls(config["thresholds"], config["weights"], config["linear_weight"],
                   reference_amplitude=config["reference_amplitude"], unit=config.get("unit", ""),
                   normalize=bool(config.get("normalize", True)))

    def to_config(self) -> dict:
        """The (already normalised) mapping :meth:`from_config` reads back."""
        return {"reference_amplitude": self.reference_amplitude, "unit": self.unit,
                "thresholds": self.threshold_fractions.tolist(), "weights": self.weights.tolist(),
                "linear_weight": self.linear_weight}

    def reset(self) -> None:
        """Demagnetised start: every play output at zero."""
        self.state[:] = 0.0

    def process(self, block) -> np.ndarray:
        """Apply H to one block of input samples; the play state carries to the next call."""
        x = np.ascontiguousarray(block, dtype=float)
        if x.ndim != 1:
            raise ValueError(f"block must be 1-D, got shape {x.shape}")
        if not np.all(np.isfinite(x)):
            # A NaN would stick in the play state for ever.
            raise ValueError("block contains NaN or inf")
        out = np.empty_like(x)
        play_kernel(x, self.thresholds, self.weights, self.linear_weight, self.state, out)
        return out

    def zero_input_width(self, amplitude: float | None = None) -> float:
        """Loop width at zero input for a symmetric oscillation of ``amplitude`` (default X_ref).

        2 * sum_i w_i * min(r_i, A - r_i) over the operators with r_i < A, in input units.
        """
        a = self.reference_amplitude if amplitude is None else float(amplitude)
        r = self.thresholds
        return float(2.0 * np.sum(self.weights * np.clip(np.minimum(r, a - r), 0.0, None)))
