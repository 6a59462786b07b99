"""Frequency-response estimation from recorded input/output series (pure numpy/scipy, no ROS).

What ``piezo-experiment frf`` uses to measure the linear vibrational dynamics of the
positioner through the topics, as the paper's DSA did for Fig. 2:

- :func:`log_spaced_bins` / :func:`multisine_table`: a periodic multisine whose lines lie
  exactly on the FFT grid of its period (no leakage when whole periods are analysed),
  log-spaced like a DSA's swept-sine points, with per-line amplitudes (e.g. raised where
  the plant is small) and the random phases of the lowest crest factor out of a few seeds.
- :func:`periodic_frf`: the FRF per line from the FFT of each whole period, averaged as
  H1 over the periods, ``H = sum_p Y_p conj(U_p) / sum_p |U_p|^2`` (more exact than Welch:
  no window, no leakage), with the coherence across periods
  ``gamma^2 = |sum_p Y_p conj(U_p)|^2 / (sum_p |U_p|^2 sum_p |Y_p|^2)`` and the standard
  error of the per-period estimates. Input is ``amplifier_input`` [V] (what the DAQ writes),
  output ``measured_position`` [um]; never the desired position.
- :func:`welch_h1`: the classical Welch H1 = S_uy / S_uu and coherence, for non-periodic
  excitation (or as a cross-check).
- :func:`compare`: magnitude error [dB] and wrapped phase error [deg] against a reference
  response over a band, and :func:`passing_band` (how far up in frequency the bounds hold).

Reference (decided for the frf command): the ZOH-discretised model,
``lti_model.PlantModel.zoh_frequency_response`` at 63 kHz, because the sampled system is
what the DAQ measures: the DAQ's hold adds a half-sample delay (14 deg at 5 kHz) that
belongs to the DAQ, not to the tube. The continuous model is compared as well.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import scipy.signal

__all__ = ["FrfEstimate", "compare", "crest_factor", "log_spaced_bins", "multisine_table", "passing_band",
           "periodic_frf", "welch_h1", "wrap_deg"]


def wrap_deg(angle_deg):
    """Wrap angles to (-180, 180] degrees."""
    a = np.mod(np.asarray(angle_deg, dtype=float) + 180.0, 360.0) - 180.0
    return np.where(a == -180.0, 180.0, a)


def log_spaced_bins(f_min_hz: float, f_max_hz: float, n_lines: int, period_samples: int,
                    sample_rate_hz: float) -> np.ndarray:
    """Up to ``n_lines`` distinct FFT bins of a ``period_samples`` period, log-spaced in [f_min, f_max].

    Bin k is at k * fs / P. At the low end, where log spacing is finer than the grid, the
    nearest bins coincide and are merged, so fewer lines may be returned; the first line is
    the lowest bin >= f_min and the last the highest bin <= f_max.
    """
    p, fs = int(period_samples), float(sample_rate_hz)
    if p < 4 or not fs > 0:
        raise ValueError("need period_samples >= 4 and sample_rate_hz > 0")
    if not 0 < f_min_hz <= f_max_hz < fs / 2:
        raise ValueError(f"need 0 < f_min_hz <= f_max_hz < fs/2, got {f_min_hz}, {f_max_hz}")
    k_lo = max(1, math.ceil(f_min_hz * p / fs - 1e-9))
    k_hi = min(math.floor(f_max_hz * p / fs + 1e-9), (p - 1) // 2)
    if k_hi < k_lo:
        raise ValueError(f"no FFT bin (spacing {fs / p} Hz) lies in [{f_min_hz}, {f_max_hz}] Hz")
    if n_lines < 1:
        raise ValueError("n_lines must be >= 1")
    if n_lines == 1:
        return np.array([k_lo])
    bins = np.unique(np.round(np.geomspace(k_lo, k_hi, int(n_lines))).astype(int))
    return bins[(bins >= k_lo) & (bins <= k_hi)]


def crest_factor(x) -> float:
    x = np.asarray(x, dtype=float)
    x = x - np.mean(x)
    return float(np.max(np.abs(x)) / np.sqrt(np.mean(x * x)))


def multisine_table(period_samples: int, bins, amplitudes=None, seed: int = 0, tries: int = 8,
                    iterations: int = 100) -> np.ndarray:
    """One period of a multisine with lines at ``bins``, normalised to peak 1 (zero mean).

    ``amplitudes`` are the relative line amplitudes (default flat); they are kept exactly.
    Phases start uniform random (seeds ``seed .. seed + tries - 1``) and are improved by
    ``iterations`` rounds of clip-and-reproject crest-factor reduction (clip the time signal
    at 1.4 rms, keep the phases of its lines, restore the amplitudes); the lowest crest factor wins.
    """
    p = int(period_samples)
    bins = np.asarray(bins, dtype=int)
    if np.any(bins < 1) or np.any(bins >= p / 2):
        raise ValueError("bins must lie in 1 .. P/2 - 1")
    amp = np.ones(len(bins)) if amplitudes is None else np.asarray(amplitudes, dtype=float)
    if amp.shape != bins.shape or np.any(amp < 0) or not np.all(np.isfinite(amp)):
        raise ValueError("amplitudes must be finite, non-negative, one per bin")

    def synth(phi):
        spec = np.zeros(p // 2 + 1, complex)
        spec[bins] = amp * np.exp(1j * phi)
        return np.fft.irfft(spec, p)

    best, best_cf = None, np.inf
    for s in range(int(seed), int(seed) + max(1, int(tries))):
        phi = np.random.default_rng(s).uniform(-np.pi, np.pi, len(bins))
        for it in range(max(0, int(iterations)) + 1):
            x = synth(phi)
            cf = crest_factor(x)
            if cf < best_cf:
                best, best_cf = x, cf
            if it < iterations:
                rms = np.sqrt(np.mean(x * x))
                clipped = np.clip(x, -1.4 * rms, 1.4 * rms)
                phi = np.angle(np.fft.rfft(clipped)[bins])
    return best / np.max(np.abs(best))


@dataclasses.dataclass
class FrfEstimate:
    """FRF per line from whole periods.

    Attributes
    ----------
    f_hz : ndarray
        Line frequencies.
    h : ndarray of complex
        H1 over the periods, output units per input unit.
    coherence : ndarray
        gamma^2 across periods (1 = noise-free).
    h_std : ndarray
        Standard error of ``h`` from the spread of the per-period ratios Y_p / U_p.
    u_amplitude, y_amplitude : ndarray
        Mean line amplitudes (peak) of input and output.
    n_periods : int

    """

    f_hz: np.ndarray
    h: np.ndarray
    coherence: np.ndarray
    h_std: np.ndarray
    u_amplitude: np.ndarray
    y_amplitude: np.ndarray
    n_periods: int

    @property
    def magnitude_db(self) -> np.ndarray:
        return 20 * np.log10(np.abs(self.h))

    @property
    def phase_deg(self) -> np.ndarray:
        return np.degrees(np.angle(self.h))


def periodic_frf(u, y, period_samples: int, bins, sample_rate_hz: float) -> FrfEstimate:
    """FRF at ``bins`` from aligned input ``u`` and output ``y`` holding whole periods.

    ``u`` and ``y`` start at the same sample (aligned by sample index); only
    ``floor(len / P)`` whole periods are used. Requires at least 2 periods (for coherence).
    """
    p = int(period_samples)
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    if u.shape != y.shape or u.ndim != 1:
        raise ValueError("u and y must be 1-D and the same length")
    n = len(u) // p
    if n < 2:
        raise ValueError(f"need at least 2 whole periods of {p} samples, got {len(u)} samples")
    if not (np.all(np.isfinite(u[:n * p])) and np.all(np.isfinite(y[:n * p]))):
        raise ValueError("u and y must be finite over the analysed periods (missing samples?)")
    bins = np.asarray(bins, dtype=int)
    uf = np.fft.rfft(u[:n * p].reshape(n, p), axis=1)[:, bins]
    yf = np.fft.rfft(y[:n * p].reshape(n, p), axis=1)[:, bins]
    suy = np.sum(yf * np.conj(uf), axis=0)
    suu = np.sum(np.abs(uf) ** 2, axis=0)
    syy = np.sum(np.abs(yf) ** 2, axis=0)
    h = suy / suu
    with np.errstate(invalid="ignore", divide="ignore"):
        coh = np.abs(suy) ** 2 / (suu * syy)
        ratios = yf / uf
    h_std = np.std(ratios, axis=0, ddof=1) / np.sqrt(n)
    return FrfEstimate(f_hz=bins * float(sample_rate_hz) / p, h=h, coherence=np.real(coh), h_std=h_std,
                       u_amplitude=2 * np.mean(np.abs(uf), axis=0) / p,
                       y_amplitude=2 * np.mean(np.abs(yf), axis=0) / p, n_periods=n)


def welch_h1(u, y, sample_rate_hz: float, nperseg: int, f_hz=None, window: str = "hann"):
    """Welch H1 = S_uy / S_uu and coherence; at ``f_hz`` (nearest Welch bins) if given.

    Returns ``(f, h, coherence)``.
    """
    fs = float(sample_rate_hz)
    f, suu = scipy.signal.welch(u, fs, window=window, nperseg=nperseg)
    _, suy = scipy.signal.csd(u, y, fs, window=window, nperseg=nperseg)
    _, coh = scipy.signal.coherence(u, y, fs, window=window, nperseg=nperseg)
    h = suy / suu
    if f_hz is not None:
        idx = np.clip(np.round(np.asarray(f_hz) / (f[1] - f[0])).astype(int), 0, len(f) - 1)
        return f[idx], h[idx], coh[idx]
    return f, h, coh


def compare(f_hz, h_measured, h_reference, f_min_hz: float | None = None, f_max_hz: float | None = None) -> dict:
    """Errors of a measured FRF against a reference over [f_min, f_max] (default: all lines).

    Magnitude error is ``|20 log10 |H_meas / H_ref||`` [dB]; phase error is
    ``|wrap(angle(H_meas / H_ref))|`` [deg], so no unwrapping ambiguity enters.
    """
    f = np.asarray(f_hz, dtype=float)
    sel = np.ones(len(f), bool)
    if f_min_hz is not None:
        sel &= f >= f_min_hz * (1 - 1e-9)
    if f_max_hz is not None:
        sel &= f <= f_max_hz * (1 + 1e-9)
    if not sel.any():
        raise ValueError("no line in the comparison band")
    ratio = np.asarray(h_measured)[sel] / np.asarray(h_reference)[sel]
    mag = 20 * np.log10(np.abs(ratio))
    ph = wrap_deg(np.degrees(np.angle(ratio)))
    i_m, i_p = int(np.argmax(np.abs(mag))), int(np.argmax(np.abs(ph)))
    return {
        "max_mag_error_db": float(np.abs(mag[i_m])),
        "max_phase_error_deg": float(np.abs(ph[i_p])),
        "rms_mag_error_db": float(np.sqrt(np.mean(mag ** 2))),
        "rms_phase_error_deg": float(np.sqrt(np.mean(ph ** 2))),
        "worst_mag_f_hz": float(f[sel][i_m]),
        "worst_phase_f_hz": float(f[sel][i_p]),
        "f_min_hz": float(f[sel].min()),
        "f_max_hz": float(f[sel].max()),
        "n_lines": int(sel.sum()),
    }


def passing_band(f_hz, h_measured, h_reference, max_mag_db: float, max_phase_deg: float) -> float | None:
    """Highest line frequency up to which every line (from the lowest) is within both bounds.

    None if the lowest line already fails.
    """
    f = np.asarray(f_hz, dtype=float)
    order = np.argsort(f)
    ratio = (np.asarray(h_measured) / np.asarray(h_reference))[order]
    ok = (np.abs(20 * np.log10(np.abs(ratio))) <= max_mag_db) & \
         (np.abs(wrap_deg(np.degrees(np.angle(ratio)))) <= max_phase_deg)
    if not ok[0]:
        return None
    bad = np.flatnonzero(~ok)
    return float(f[order][-1] if len(bad) == 0 else f[order][bad[0] - 1])
