"""Inverse feedforward (paper Sec. 2.2): u = H y_d, with H from eq. 6 or eq. 8.

Frequency-domain design
-----------------------
``G`` below is the ZOH-discretised model, G_d(e^{j w T}) = ``model.zoh_frequency_response``:
the DAQ holds each sample of u, so G_d (not the continuous G(j w)) maps the sampled input to
the sampled output exactly, and an inverse of G_d is exact on sampled signals when the truth
equals the model. Modes:

* ``dc_gain``          H = 1 / G(0)                                    (the paper's DC-gain case)
* ``exact_inverse``    H = G^-1                                        (eq. 6, u_ff = G^-1 y_d)
* ``optimal_inverse``  H = G^* Q / (R + G^* Q G)                       (eq. 8, u_opt = H y_d)

eq. 8 minimises the cost of eq. 7, J(u) = int u^* R u + (y - y_d)^* Q (y - y_d), frequency by
frequency. Units: u in V (``amplifier_input``), y in um, G in um/V. Q is dimensionless and R is
in (um/V)^2, so both terms of J are um^2: R = 1e-4 means one volt of input costs as much as
0.01 um of tracking error. Q = q is flat (``error_weight_q``); R(f) = r * (1 + (f /
r_corner)^(2 r_order)) when r_corner > 0 (penalise input above a corner: sec. 2.2.1's trade of
tracking for input size where the model is least trusted), else r. R = 0 gives the exact inverse.

Why the inverse is two-sided, and how long
------------------------------------------
H is applied as the stable, non-causal inverse: the two-sided impulse response h[n],
n = -preview .. tail, of H on the unit circle (:class:`InverseFIR`). With the Table 1/2 models:

* the non-minimum-phase zeros 17376 ± 33163j rad/s (Table 2: 19505 ± 33323j) map outside the
  unit circle; inverting them stably gives an *anticausal* part, which decays fast (|z| ~ 1.32,
  a few tens of samples at 63 kHz); the ZOH relative degree adds one sample of advance;
* the lightly damped zeros -82.77 ± 2535j rad/s become lightly damped poles of the inverse: a
  slow *causal* tail (time constant 1 / 82.77 s ~ 12 ms, ~760 samples at 63 kHz);
* with R > 0 the poles of the optimal inverse are the roots of R + G^* Q G, which come in
  mirror-image pairs (z and 1 / z^*): near the lightly damped zeros this adds an equally slow
  *anticausal* part, so the optimal inverse needs a long preview as well as a long tail.

The preview is the latency: output u[n] needs y_d up to n + preview. The trajectory is known in
advance (a pure function of the sample index), so the node computes ahead by the preview.

Streaming is not done here: ``piezo_feedforward.stream.StreamingInverse`` applies the taps block
by block, output index = input index (u[n] is aligned with y_d[n]).
"""

from __future__ import annotations

import math

import numpy as np

from piezo_model.defaults import SAMPLE_RATE_HZ

__all__ = ["MODES", "InverseFIR", "input_weight", "inverse_response", "periodic_inverse", "tracking_weight"]

#: The FIR modes of the feedforward (paper Sec. 2.2 and 3): DC gain, eq. 6, eq. 8.
MODES = ("dc_gain", "exact_inverse", "optimal_inverse")


# ----------------------------------------------------------------------------- weights (eq. 7)
def tracking_weight(f_hz, error_weight_q: float = 1.0) -> np.ndarray:
    """Q(f) of eq. 7 [dimensionless]: flat, ``error_weight_q`` at every frequency."""
    f = np.atleast_1d(np.asarray(f_hz, dtype=float))
    return np.full(f.shape, float(error_weight_q))


def input_weight(f_hz, input_weight_r: float = 0.0, r_corner_hz: float = 0.0, r_order: int = 2) -> np.ndarray:
    """R(f) of eq. 7 [(um/V)^2]: r, growing as (f / r_corner)^(2 r_order) above ``r_corner_hz`` if > 0."""
    f = np.abs(np.atleast_1d(np.asarray(f_hz, dtype=float)))
    if r_corner_hz > 0:
        return input_weight_r * (1.0 + (f / r_corner_hz) ** (2 * r_order))
    return np.full(f.shape, float(input_weight_r))


def _check_weights(mode, error_weight_q, input_weight_r, r_corner_hz, r_order):
    if mode not in MODES:
        raise ValueError(f"unknown inverse mode {mode!r}; choose one of {MODES}")
    for name, value in (("error_weight_q", error_weight_q), ("input_weight_r", input_weight_r),
                        ("r_corner_hz", r_corner_hz)):
        if not (np.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
    if mode == "optimal_inverse" and not error_weight_q > 0:
        raise ValueError("error_weight_q must be > 0 (with Q = 0 the optimal input is u = 0)")
    if int(r_order) != r_order or r_order < 1:
        raise ValueError(f"r_order must be an integer >= 1, got {r_order!r}")


def inverse_response(model, f_hz, sample_rate_hz: float = SAMPLE_RATE_HZ, mode: str = "optimal_inverse",
                     error_weight_q: float = 1.0, input_weight_r: float = 0.0, r_corner_hz: float = 0.0,
                     r_order: int = 2) -> np.ndarray:
    """H(f) [V/um] such that u = H y_d, from the ZOH-discretised model G_d.

    Parameters
    ----------
    model : PlantModel
        G of eq. 9 (:func:`piezo_model.lti.load_model`).
    f_hz : array_like
        Frequencies [Hz], |f| <= fs / 2 (negative f gives the conjugate).
    sample_rate_hz : float
        fs of the ZOH discretisation [Hz].
    mode : {'dc_gain', 'exact_inverse', 'optimal_inverse'}
        H = 1 / G(0); H = 1 / G_d (eq. 6); H = G_d^* Q / (R + G_d^* Q G_d) (eq. 8).
    error_weight_q
        Q of eq. 7 (see :func:`tracking_weight`).
    input_weight_r, r_corner_hz, r_order
        R(f) of eq. 7 in (um/V)^2 (see :func:`input_weight`). R = 0 gives eq. 6.

    Returns
    -------
    ndarray of complex
        H at ``f_hz``.

    """
    _check_weights(mode, error_weight_q, input_weight_r, r_corner_hz, r_order)
    f = np.atleast_1d(np.asarray(f_hz, dtype=float))
    if mode == "dc_gain":
        return np.full(f.shape, 1.0 / model.dc_gain(), dtype=complex)
    g_d = model.zoh_frequency_response(np.abs(f), sample_rate_hz)
    g_d = np.where(f < 0, g_d.conj(), g_d)
    if mode == "exact_inverse":
        return 1.0 / g_d
    q = tracking_weight(f, error_weight_q)
    r = input_weight(f, input_weight_r, r_corner_hz, r_order)
    return g_d.conj() * q / (r + q * np.abs(g_d) ** 2)  # eq. 8


def _rfft_response(model, n: int, sample_rate_hz: float, **params) -> np.ndarray:
    """H on the rfft grid of length n, Nyquist bin made real (a real signal's spectrum is real there)."""
    f = np.arange(n // 2 + 1) * (sample_rate_hz / n)
    h = inverse_response(model, f, sample_rate_hz, **params)
    h[0] = h[0].real
    if n % 2 == 0:
        h[-1] = h[-1].real
    return h


def periodic_inverse(model, y_d_one_period, sample_rate_hz: float = SAMPLE_RATE_HZ, **params) -> np.ndarray:
    """Periodic steady-state input for one period of y_d, by FFT (the reference implementation).

    U[k] = H(f_k) Y_d[k] on the rfft grid f_k = k fs / P, so u is exactly periodic and, with
    truth = model, the sampled ZOH system's steady-state output equals y_d.

    Parameters
    ----------
    model : PlantModel
        G of eq. 9.
    y_d_one_period : array_like
        y_d [um] over exactly one period (P samples).
    sample_rate_hz : float
        fs [Hz] of y_d and of the ZOH discretisation.
    **params
        ``mode`` and the weights of :func:`inverse_response`.

    Returns
    -------
    ndarray
        u [V] over the same period.

    """
    y = np.asarray(y_d_one_period, dtype=float)
    if y.ndim != 1 or len(y) < 1:
        raise ValueError("y_d_one_period must be a non-empty 1-D array")
    h = _rfft_response(model, len(y), sample_rate_hz, **params)
    return np.fft.irfft(h * np.fft.rfft(y), len(y))


# ------------------------------------------------------------------------------ two-sided FIR
class InverseFIR:
    """Two-sided FIR h[n], n = -preview .. tail, approximating H (the stable non-causal inverse).

    Designed by sampling H on a dense FFT grid of length L (>= 2^18, doubled until the
    time-aliased energy is negligible), inverse FFT, circular shift to centre n = 0 and
    truncation. ``preview_samples`` and ``tail_samples`` are either given, or the smallest lengths
    whose discarded part on each side is at most ``tolerance / 2`` of a scale:

    * ``criterion='l1'`` (default, tolerance 1e-7): sum |h[n]| discarded <= tolerance / 2 * |H(0)|.
      The truncation error of the output is at most sum |discarded h| * max |y_d|, so this keeps
      the streamed output within ~1e-7 of the FFT reference relative to u ~ y_d / G(0).
    * ``criterion='energy'`` (tolerance 1e-14): sum h[n]^2 discarded <= tolerance / 2 * sum h^2.
      The exact inverse's energy is dominated by its large alternating high-frequency taps (the
      ZOH sampling zero near z = -0.67 and the one-sample advance), so this cuts the slow tail
      where it still matters at low frequency (~1e-3 relative error at DC for Table 2); kept for
      comparison only.

    Parameters
    ----------
    model : PlantModel
    sample_rate_hz : float
    mode, weights
        As :func:`inverse_response`.
    preview_samples, tail_samples : int, optional
        Fixed lengths of the anticausal / causal parts; None for automatic.
    tolerance : float, optional
        Discarded fraction for the automatic lengths (default 1e-7 for 'l1', 1e-14 for 'energy').
    criterion : {'l1', 'energy'}
        What the tolerance measures (see above).
    min_grid_length : int
        Smallest dense-grid length L.

    Attributes
    ----------
    taps : ndarray
        h[-preview], ..., h[0], ..., h[tail]  [V/um].
    preview_samples, tail_samples, latency_samples : int
        latency = preview: output u[n] needs y_d up to n + preview.
    latency_s : float
    grid_length : int
    discarded_energy_fraction, discarded_l1 : float
        What the truncation dropped (fraction of sum h^2; sum |h| in V/um).

    """

    def __init__(self, model, sample_rate_hz: float = SAMPLE_RATE_HZ, mode: str = "optimal_inverse",
                 preview_samples: int | None = None, tail_samples: int | None = None, tolerance: float | None = None,
                 criterion: str = "l1",
                 min_grid_length: int = 2**18, max_grid_length: int = 2**24, **weights):
        for name, value in (("preview_samples", preview_samples), ("tail_samples", tail_samples)):
            if value is not None and (int(value) != value or value < 0):
                raise ValueError(f"{name} must be a non-negative integer or None, got {value!r}")
        self.sample_rate_hz = float(sample_rate_hz)
        self.mode = mode
        self.params = dict(mode=mode, **weights)
        if criterion not in ("l1", "energy"):
            raise ValueError(f"criterion must be 'l1' or 'energy', got {criterion!r}")
        if tolerance is None:
            tolerance = 1e-7 if criterion == "l1" else 1e-14
        if not (0 < tolerance < 1):
            raise ValueError(f"tolerance must be in (0, 1), got {tolerance!r}")
        self.criterion, self.tolerance = criterion, float(tolerance)
        length = 1 << max(4, math.ceil(math.log2(max(16, min_grid_length))))
        while True:
            spectrum = _rfft_response(model, length, self.sample_rate_hz, **self.params)
            h = np.fft.irfft(spectrum, length)
            size = np.abs(h) if criterion == "l1" else h**2
            # l1: relative to |H(0)| (bounds the error on a slow trajectory relative to u);
            # energy: relative to sum h^2 (dominated by the large high-frequency taps).
            scale = abs(spectrum[0].real) if criterion == "l1" else float(np.sum(size))
            # Near |n| = L/2 the periodic (time-aliased) response wraps: every tap there must be
            # negligible against the per-tap share of the tolerance, or at the FFT's rounding floor.
            mid = float(np.max(np.abs(h[length * 3 // 8: length * 5 // 8])))
            per_tap = 1e-3 * tolerance * scale / length
            allowed = max(per_tap if criterion == "l1" else math.sqrt(per_tap), 1e3 * np.finfo(float).eps
                          * float(np.max(np.abs(h))))
            if mid <= allowed or length >= max_grid_length:
                break
            length *= 2
        self.grid_length = length
        half = length // 2
        causal = size[:half]                 # n = 0, 1, ..., L/2 - 1
        anticausal = size[: half - 1: -1]    # n = -1, -2, ..., -L/2
        threshold = 0.5 * tolerance * scale
        if tail_samples is None:
            suffix = np.cumsum(causal[::-1])[::-1]          # suffix[i] = size at n >= i
            tail_samples = max(int(np.argmax(suffix <= threshold)) - 1, 0) if suffix[-1] <= threshold else half - 1
        if preview_samples is None:
            suffix = np.cumsum(anticausal[::-1])[::-1]      # suffix[j] = size at n <= -(j + 1)
            preview_samples = int(np.argmax(suffix <= threshold)) if suffix[-1] <= threshold else half
        self.preview_samples = int(min(preview_samples, half))
        self.tail_samples = int(min(tail_samples, half - 1))
        p, t = self.preview_samples, self.tail_samples
        self.taps = np.concatenate([h[length - p:] if p else np.zeros(0), h[: t + 1]])
        energy = float(np.sum(h**2))
        self.discarded_energy_fraction = max(0.0, 1.0 - float(np.sum(self.taps**2)) / energy) if energy > 0 else 0.0
        self.discarded_l1 = float(np.sum(np.abs(h)) - np.sum(np.abs(self.taps)))

    @property
    def latency_samples(self) -> int:
        return self.preview_samples

    @property
    def latency_s(self) -> float:
        return self.preview_samples / self.sample_rate_hz

    @property
    def n_taps(self) -> int:
        return len(self.taps)

    @property
    def tap_indices(self) -> np.ndarray:
        """Index n of each tap: -preview .. tail."""
        return np.arange(-self.preview_samples, self.tail_samples + 1)

    def frequency_response(self, f_hz) -> np.ndarray:
        """Response of the truncated FIR, sum_n h[n] e^{-j w n T}."""
        w = 2 * np.pi * np.atleast_1d(np.asarray(f_hz, dtype=float)) / self.sample_rate_hz
        return np.exp(-1j * np.outer(w, self.tap_indices)) @ self.taps
