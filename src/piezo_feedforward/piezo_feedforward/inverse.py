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
0.01 um of tracking error. Q(f) = q * shape_Q(f), shape_Q = 1 / (1 + (f / q_corner)^(2 q_order))
when q_corner > 0 (stop asking for tracking above a corner), else 1. R(f) = r * (1 + (f /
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

Streaming convention
--------------------
:class:`StreamingInverse` indexes output like input: u[n] is aligned with y_d[n] (published
with the same first_sample as y_d[n], later in wall time). Before the first input sample the
input is held at the first sample's value.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.fft

__all__ = [
    "MODES",
    "InverseFIR",
    "StreamingInverse",
    "crossfade",
    "input_weight",
    "inverse_response",
    "periodic_inverse",
    "predict_limits",
    "stream_peaks",
    "tracking_weight",
    "transition_ramp",
]

MODES = ("dc_gain", "exact_inverse", "optimal_inverse")
DEFAULT_SAMPLE_RATE_HZ = 63000.0


# ----------------------------------------------------------------------------- weights (eq. 7)
def tracking_weight(f_hz, error_weight_q: float = 1.0, q_corner_hz: float = 0.0, q_order: int = 2) -> np.ndarray:
    """Q(f) of eq. 7 [dimensionless]: q, rolled off above ``q_corner_hz`` if it is > 0."""
    f = np.abs(np.atleast_1d(np.asarray(f_hz, dtype=float)))
    if q_corner_hz > 0:
        return error_weight_q / (1.0 + (f / q_corner_hz) ** (2 * q_order))
    return np.full(f.shape, float(error_weight_q))


def input_weight(f_hz, input_weight_r: float = 0.0, r_corner_hz: float = 0.0, r_order: int = 2) -> np.ndarray:
    """R(f) of eq. 7 [(um/V)^2]: r, growing as (f / r_corner)^(2 r_order) above ``r_corner_hz`` if > 0."""
    f = np.abs(np.atleast_1d(np.asarray(f_hz, dtype=float)))
    if r_corner_hz > 0:
        return input_weight_r * (1.0 + (f / r_corner_hz) ** (2 * r_order))
    return np.full(f.shape, float(input_weight_r))


def _check_weights(mode, error_weight_q, input_weight_r, r_corner_hz, r_order, q_corner_hz, q_order):
    if mode not in MODES:
        raise ValueError(f"unknown inverse mode {mode!r}; choose one of {MODES}")
    for name, value in (("error_weight_q", error_weight_q), ("input_weight_r", input_weight_r),
                        ("r_corner_hz", r_corner_hz), ("q_corner_hz", q_corner_hz)):
        if not (np.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
    if mode == "optimal_inverse" and not error_weight_q > 0:
        raise ValueError("error_weight_q must be > 0 (with Q = 0 the optimal input is u = 0)")
    for name, value in (("r_order", r_order), ("q_order", q_order)):
        if int(value) != value or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")


def inverse_response(model, f_hz, sample_rate_hz: float = DEFAULT_SAMPLE_RATE_HZ, mode: str = "optimal_inverse",
                     error_weight_q: float = 1.0, input_weight_r: float = 0.0, r_corner_hz: float = 0.0,
                     r_order: int = 2, q_corner_hz: float = 0.0, q_order: int = 2) -> np.ndarray:
    """H(f) [V/um] such that u = H y_d, from the ZOH-discretised model G_d.

    Parameters
    ----------
    model : PlantModel
        G of eq. 9 (``lti_model.load_model``).
    f_hz : array_like
        Frequencies [Hz], |f| <= fs / 2 (negative f gives the conjugate).
    sample_rate_hz : float
        fs of the ZOH discretisation [Hz].
    mode : {'dc_gain', 'exact_inverse', 'optimal_inverse'}
        H = 1 / G(0); H = 1 / G_d (eq. 6); H = G_d^* Q / (R + G_d^* Q G_d) (eq. 8).
    error_weight_q, q_corner_hz, q_order
        Q(f) of eq. 7 (see :func:`tracking_weight`).
    input_weight_r, r_corner_hz, r_order
        R(f) of eq. 7 in (um/V)^2 (see :func:`input_weight`). R = 0 gives eq. 6.

    Returns
    -------
    ndarray of complex
        H at ``f_hz``.

    """
    _check_weights(mode, error_weight_q, input_weight_r, r_corner_hz, r_order, q_corner_hz, q_order)
    f = np.atleast_1d(np.asarray(f_hz, dtype=float))
    if mode == "dc_gain":
        return np.full(f.shape, 1.0 / model.dc_gain(), dtype=complex)
    g_d = model.zoh_frequency_response(np.abs(f), sample_rate_hz)
    g_d = np.where(f < 0, g_d.conj(), g_d)
    if mode == "exact_inverse":
        return 1.0 / g_d
    q = tracking_weight(f, error_weight_q, q_corner_hz, q_order)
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


def periodic_inverse(model, y_d_one_period, sample_rate_hz: float = DEFAULT_SAMPLE_RATE_HZ, **params) -> np.ndarray:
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

    def __init__(self, model, sample_rate_hz: float = DEFAULT_SAMPLE_RATE_HZ, mode: str = "optimal_inverse",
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

    def apply_periodic(self, y_d_one_period) -> np.ndarray:
        """Steady-state FIR output for a periodic input (circular convolution), for checks."""
        y = np.asarray(y_d_one_period, dtype=float)
        n = len(y)
        folded = np.zeros(n)
        np.add.at(folded, np.mod(self.tap_indices, n), self.taps)
        return np.fft.irfft(np.fft.rfft(folded) * np.fft.rfft(y), n)


class StreamingInverse:
    """Block-by-block two-sided FIR with carried state (uniformly partitioned overlap-save).

    ``push(block)`` appends contiguous input samples y_d and returns the outputs that are now
    complete. u[n] = sum_m h[m] y_d[n - m], m = -preview .. tail, so u[n] needs y_d up to
    n + preview: output lags input by at least the preview. Output index n is aligned with input
    index n (``first_output_sample`` is the index of the first sample the last push returned).
    Before the first input sample, the input is held at that sample's value.

    Output is computed in fixed internal segments of B = ``segment_samples`` outputs, so the
    result is bit-identical whatever the block sizes pushed; outputs are returned in whole
    segments (a push may return nothing). Choose ``segment_samples`` equal to the node's block
    size to add no wall-time delay. The taps are split into P = ceil(taps / B) partitions of B;
    each segment costs one FFT and one inverse FFT of 2B points and P spectral multiply-adds
    over a delay line of the past input spectra (Wefers, *Partitioned convolution algorithms
    for real-time auralization*, 2015), instead of one FFT pair over B + taps points per segment:
    at 200-400 kS/s, where the preview alone is 10-20 k taps, that is several times cheaper.

    Parameters
    ----------
    fir : InverseFIR
    segment_samples : int
        Outputs per internal segment.
    start_sample : int
        Sample index of the first input sample.

    """

    def __init__(self, fir: InverseFIR, segment_samples: int = 1024, start_sample: int = 0):
        if int(segment_samples) != segment_samples or segment_samples < 1:
            raise ValueError(f"segment_samples must be a positive integer, got {segment_samples!r}")
        self.fir = fir
        self.segment_samples = int(segment_samples)
        self._taps = np.asarray(fir.taps, dtype=float)
        seg, n_taps = self.segment_samples, len(self._taps)
        self._partitions = -(-n_taps // seg)
        padded = np.zeros(self._partitions * seg)
        padded[:n_taps] = self._taps
        # H_p = FFT_2B of partition p (taps p B .. p B + B - 1), one row per partition.
        self._taps_spectra = scipy.fft.rfft(padded.reshape(self._partitions, seg), 2 * seg, axis=1)
        self.reset(start_sample)

    def reset(self, start_sample: int = 0) -> None:
        """Forget all input; the next push starts at ``start_sample`` (held before it)."""
        seg, p = self.segment_samples, self._partitions
        self._pending = np.zeros(0)              # input not yet forming a whole segment
        self._previous = np.zeros(seg)           # the last whole input segment
        # Delay line of input spectra, stored twice so that rows w .. w + P - 1 are always
        # X_k, X_(k-1), ..., X_(k-P+1) as one contiguous view (no copy per segment).
        self._spectra = np.zeros((2 * p, seg + 1), dtype=complex)
        self._write = 0
        self._discard = 0
        self._started = False
        self.next_input_sample = int(start_sample)
        self.next_output_sample = int(start_sample)
        self.first_output_sample = int(start_sample)

    @property
    def latency_samples(self) -> int:
        return self.fir.preview_samples

    def _segment(self, x: np.ndarray) -> np.ndarray:
        """One input segment in, the output segment aligned with it out."""
        seg, p = self.segment_samples, self._partitions
        spectrum = scipy.fft.rfft(np.concatenate([self._previous, x]), 2 * seg)
        self._previous = x
        self._write = (self._write - 1) % p
        self._spectra[self._write] = spectrum
        self._spectra[self._write + p] = spectrum
        acc = np.einsum("pk,pk->k", self._spectra[self._write:self._write + p], self._taps_spectra)
        return scipy.fft.irfft(acc, 2 * seg)[seg:]

    def push(self, block) -> np.ndarray:
        """Append input samples; return the newly completed output samples (may be empty).

        The returned array covers sample indices ``first_output_sample`` ..
        ``first_output_sample + len - 1`` (aligned with the input indices).
        """
        x = np.asarray(block, dtype=float).ravel()
        if not np.all(np.isfinite(x)):
            raise ValueError("input block holds non-finite values")
        self.first_output_sample = self.next_output_sample
        if len(x) == 0:
            return np.zeros(0)
        seg, n_taps = self.segment_samples, len(self._taps)
        if not self._started:
            # The filter's input stream starts tail samples before the first input, held at x[0];
            # output n = start is the causal FIR h at stream position n_taps - 1. Segments are
            # aligned so that the P-th is [n_taps - 1, n_taps - 1 + B); the P before it only fill
            # the delay line (their outputs are discarded) and reach below the stream's start,
            # where nothing but the zero padding of the last partition meets them: zeros there.
            lead = self._partitions * seg - (n_taps - 1)
            self._pending = np.concatenate([np.zeros(lead), np.full(self.fir.tail_samples, x[0])])
            self._discard = self._partitions
            self._started = True
        self._pending = np.concatenate([self._pending, x])
        self.next_input_sample += len(x)
        n_segments = len(self._pending) // seg
        outs = []
        for i in range(n_segments):
            y = self._segment(self._pending[i * seg:(i + 1) * seg].copy())
            if self._discard:
                self._discard -= 1
            else:
                outs.append(y)
        self._pending = self._pending[n_segments * seg:].copy()
        if not outs:
            return np.zeros(0)
        out = np.concatenate(outs)
        self.next_output_sample += len(out)
        return out


# --------------------------------------------------------------------------- drive limits
def stream_peaks(u, sample_rate_hz: float, amplifier_gain: float, voltage_limit_v: float = np.inf,
                 current_limit_a: float = np.inf, load_capacitance_f: float | None = None,
                 drive: str = "voltage") -> dict:
    """Peak drive quantities of a stretch of streamed amplifier input u [V] (not one period).

    Time domain: v = g u (``drive='voltage'``) or q = g u (``drive='charge'``, v = q / C_L), and
    the current i = C_L dv/dt or dq/dt from first differences of the samples, what the
    amplifier is asked for from one sample to the next. :func:`predict_limits` is for whole
    periods: on an arbitrary stretch its spectral derivative would read the jump between the
    stretch's two ends as a step and report a current the stream never asks for.

    Returns
    -------
    dict
        ``peak_input_v``, ``peak_output_v``, ``peak_current_a`` (None where C_L is needed and
        missing), ``peak_slew_v_per_s``, ``voltage_exceeded``, ``current_exceeded`` and
        ``warning`` (empty string if within limits).

    """
    if drive not in ("voltage", "charge"):
        raise ValueError(f"drive must be 'voltage' or 'charge', got {drive!r}")
    u = np.asarray(u, dtype=float).ravel()
    if len(u) < 2:
        raise ValueError("u must hold at least two samples")
    c_l = None if load_capacitance_f is None else float(load_capacitance_f)
    peak_u = float(np.max(np.abs(u)))
    peak_du = float(np.max(np.abs(np.diff(u)))) * sample_rate_hz   # [V/s] of the input
    g = float(amplifier_gain)
    if drive == "voltage":
        peak_v, slew = abs(g) * peak_u, abs(g) * peak_du
        current = None if c_l is None else c_l * slew
    else:
        peak_v = None if c_l is None else abs(g) * peak_u / c_l
        slew = None if c_l is None else abs(g) * peak_du / c_l
        current = abs(g) * peak_du
    v_over = peak_v is not None and peak_v > voltage_limit_v
    i_over = current is not None and current > current_limit_a
    parts = []
    if v_over:
        parts.append(f"peak {peak_v:.4g} V > limit {voltage_limit_v:.4g} V")
    if i_over:
        parts.append(f"peak {current:.4g} A > limit {current_limit_a:.4g} A")
    warning = f"{drive} drive saturates: " + ", ".join(parts) if parts else ""
    return {"peak_input_v": peak_u, "peak_output_v": peak_v, "peak_current_a": current, "peak_slew_v_per_s": slew,
            "voltage_exceeded": v_over, "current_exceeded": i_over, "warning": warning}


def predict_limits(u, sample_rate_hz: float, amplifier_gain: float, voltage_limit_v: float = np.inf,
                   current_limit_a: float = np.inf, load_capacitance_f: float | None = None,
                   drive: str = "voltage") -> dict:
    """Peak drive quantities of an input u [V] (one period, periodic), and which harmonic saturates.

    The amplifier turns u into the piezo voltage v = g u (``drive='voltage'``, g in V/V) or the
    charge q = g u (``drive='charge'``, g in C/V, v = q / C_L). The current is i = C_L dv/dt
    (voltage drive) or dq/dt (charge drive); derivatives are spectral (exact for the periodic,
    band-limited signal the amplifier reconstructs).

    Parameters
    ----------
    u : array_like
        One period of amplifier input [V].
    sample_rate_hz : float
        fs [Hz] of u.
    amplifier_gain : float
        g: V/V (voltage drive) or C/V (charge drive, C_s of eq. 5).
    voltage_limit_v, current_limit_a : float
        Amplifier limits on |v| [V] and |i| [A].
    load_capacitance_f : float, optional
        C_L [F]; needed for the current (voltage drive) or the voltage (charge drive).
    drive : {'voltage', 'charge'}
        Amplifier type (Table 1 or Table 2 set-up).

    Returns
    -------
    dict
        ``peak_input_v``, ``peak_output_v``, ``peak_charge_c``, ``peak_slew_v_per_s``,
        ``peak_current_a`` (None where C_L is needed and missing), ``voltage_exceeded``,
        ``current_exceeded``, ``saturating_frequency_hz`` (lowest harmonic whose own amplitude
        exceeds the violated limit, else the largest contributor; None if within limits),
        ``saturating_quantity`` and ``warning`` (empty string if within limits).

    """
    if drive not in ("voltage", "charge"):
        raise ValueError(f"drive must be 'voltage' or 'charge', got {drive!r}")
    u = np.asarray(u, dtype=float).ravel()
    if len(u) < 2:
        raise ValueError("u must hold at least two samples (one period)")
    n = len(u)
    c_l = None if load_capacitance_f is None else float(load_capacitance_f)
    f = np.arange(n // 2 + 1) * (sample_rate_hz / n)
    spec_u = np.fft.rfft(u)
    jw = 2j * np.pi * f
    if n % 2 == 0:
        jw[-1] = 0.0  # the Nyquist bin has no defined derivative for a real signal
    one_sided = np.full(len(f), 2.0 / n)  # harmonic amplitude = 2 |X_k| / n ...
    one_sided[0] = 1.0 / n                 # ... except DC (and Nyquist)
    if n % 2 == 0:
        one_sided[-1] = 1.0 / n

    if drive == "voltage":
        spec_v = amplifier_gain * spec_u
        spec_q = None if c_l is None else c_l * spec_v
    else:
        spec_q = amplifier_gain * spec_u
        spec_v = None if c_l is None else spec_q / c_l
    spec_i = None if spec_q is None else jw * spec_q

    def peak(spec):
        return None if spec is None else float(np.max(np.abs(np.fft.irfft(spec, n))))

    result = {
        "peak_input_v": float(np.max(np.abs(u))),
        "peak_output_v": peak(spec_v),
        "peak_charge_c": peak(spec_q),
        "peak_slew_v_per_s": peak(None if spec_v is None else jw * spec_v),
        "peak_current_a": peak(spec_i),
    }
    result["voltage_exceeded"] = result["peak_output_v"] is not None and result["peak_output_v"] > voltage_limit_v
    result["current_exceeded"] = result["peak_current_a"] is not None and result["peak_current_a"] > current_limit_a
    result["saturating_frequency_hz"] = None
    result["saturating_quantity"] = None
    result["warning"] = ""
    messages = []
    for exceeded, spec, limit, name, unit in ((result["voltage_exceeded"], spec_v, voltage_limit_v, "voltage", "V"),
                                              (result["current_exceeded"], spec_i, current_limit_a, "current", "A")):
        if not exceeded:
            continue
        amplitude = np.abs(spec) * one_sided
        over = np.nonzero(amplitude > limit)[0]
        k = int(over[0]) if len(over) else int(np.argmax(amplitude))
        if result["saturating_frequency_hz"] is None or f[k] < result["saturating_frequency_hz"]:
            result["saturating_frequency_hz"] = float(f[k])
            result["saturating_quantity"] = name
        peak_value = result["peak_output_v"] if name == "voltage" else result["peak_current_a"]
        how = "alone exceeds the limit" if len(over) else "is the largest contributor"
        messages.append(f"{drive} drive saturates in {name}: peak {peak_value:.4g} {unit} > limit {limit:.4g} {unit}; "
                        f"the {f[k]:.6g} Hz harmonic ({amplitude[k]:.4g} {unit}) {how}")
    result["warning"] = "; ".join(messages)
    return result


# ----------------------------------------------------------------------- runtime transitions
def transition_ramp(u_old_last: float, u_new_first: float, max_step: float) -> np.ndarray:
    """Raised-cosine samples strictly between ``u_old_last`` and ``u_new_first``.

    u_k = a + (b - a) (1 - cos(pi k / (M + 1))) / 2, k = 1 .. M, with the smallest M for which
    no step (including the two end steps) exceeds ``max_step``. Empty if |b - a| <= max_step.
    """
    if not (np.isfinite(max_step) and max_step > 0):
        raise ValueError(f"max_step must be positive and finite, got {max_step!r}")
    a, b = float(u_old_last), float(u_new_first)
    d = abs(b - a)
    if d <= max_step:
        return np.zeros(0)
    # Largest step of the raised cosine over M + 1 intervals is d sin(pi / (2 (M + 1))).
    m = max(1, math.ceil(math.pi / (2 * math.asin(max_step / d))) - 1)
    while d * math.sin(math.pi / (2 * (m + 1))) > max_step:
        m += 1
    k = np.arange(1, m + 1)
    return a + (b - a) * 0.5 * (1 - np.cos(np.pi * k / (m + 1)))


def crossfade(old_block, new_block, fade_position: int = 0, fade_length: int | None = None) -> np.ndarray:
    """(1 - w) old + w new with a raised-cosine weight w rising from 0 to 1.

    The fade spans ``fade_length`` samples (default: this block); ``fade_position`` is the index
    of this block's first sample within the fade, so a fade can span several blocks:
    w[k] = (1 - cos(pi (k + 1) / (L + 1))) / 2 for 0 <= k < L, 0 before, 1 after. The weights
    never reach 0 or 1 inside the fade, and the step each sample adds is at most
    |new - old| * sin(pi / (2 (L + 1))) plus the signals' own steps.
    """
    old = np.asarray(old_block, dtype=float)
    new = np.asarray(new_block, dtype=float)
    if old.shape != new.shape:
        raise ValueError(f"old and new blocks differ in shape: {old.shape} vs {new.shape}")
    length = len(old) if fade_length is None else int(fade_length)
    if length < 1:
        raise ValueError("fade_length must be >= 1")
    k = np.arange(len(old)) + int(fade_position)
    w = 0.5 * (1 - np.cos(np.pi * np.clip(k + 1, 0, length + 1) / (length + 1)))
    return (1 - w) * old + w * new
