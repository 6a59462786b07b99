"""Rational-model identification from a measured frequency response (pure numpy/scipy, no ROS).

``piezo-experiment identify`` (:mod:`piezo_experiments.identify_cmd`) measures the FRF through the
topics; this module turns it into a model of the paper's eq. 9,

    G(s) = k prod_m (s - z_m) / prod_n (s - p_n)      (default 4 zeros, 6 poles),

written as a model YAML the feedforward node loads like Tables 1 and 2.

Method
------
1. Sampling removed (:func:`remove_zoh`): the measured response is the sampled system (the DAQ's
   zero-order hold; the simulator's amplifier ZOH x tube FOH equals it within 0.6 deg up to 5 kHz).
   It is multiplied by G_ref(j w) / G_ref,zoh(e^{j w T}) of a reference model, which removes the
   hold's half-sample delay and sinc droop; :func:`identify` repeats this with its own fit as the
   reference (the ratio barely depends on the model, and the second pass makes it self-consistent).
2. Sanathanan-Koerner iterations (:func:`sk_fit`): linearised least squares
   min sum |w (N(s) - H D(s)) / D_prev(s)|^2 over the polynomial coefficients (frequency scaled
   by the geometric mean of the band, columns normalised), D_prev from the previous iteration,
   unstable poles reflected into the left half plane.
3. Refinement by nonlinear least squares (scipy.optimize.least_squares, trust region) of the
   log-error log(G(j w) / H) - real part log-magnitude [Np], imaginary part phase [rad] - weighted
   by 1 / (relative standard error of H), over a factored parameterisation: every pair of roots is
   a quadratic s^2 + a s + b (so a complex pair may become two real roots and back), poles with
   a, b > 0 (stable by construction), zeros free (non-minimum-phase allowed, as Tables 1-2 have).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.optimize

__all__ = ["FitResult", "fit_error", "identify", "match_roots", "model_from_fit", "remove_zoh", "root_table",
           "sk_fit", "zpk_response", "fit_measured"]


def zpk_response(zeros, poles, gain, f_hz) -> np.ndarray:
    s = 2j * np.pi * np.atleast_1d(np.asarray(f_hz, float))
    zeros, poles = np.asarray(zeros, complex), np.asarray(poles, complex)
    return gain * np.prod(s[:, None] - zeros[None, :], axis=1) / np.prod(s[:, None] - poles[None, :], axis=1)


def remove_zoh(f_hz, h, reference_model, sample_rate_hz: float) -> np.ndarray:
    """H * G_ref(j w) / G_ref,zoh(e^{j w T}): the continuous response behind a sampled one."""
    f = np.asarray(f_hz, float)
    return np.asarray(h) * reference_model.frequency_response(f) / reference_model.zoh_frequency_response(f,
                                                                                                    sample_rate_hz)


# ----------------------------------------------------------------------------- SK iterations
def _real_roots_conj(r: np.ndarray) -> np.ndarray:
    """Clean numerically computed roots of a real polynomial: real where nearly real, exact conjugates."""
    r = np.asarray(r, complex)
    out = []
    used = np.zeros(len(r), bool)
    for i, x in enumerate(r):
        if used[i]:
            continue
        used[i] = True
        if abs(x.imag) <= 1e-9 * max(1.0, abs(x)):
            out.append(complex(x.real, 0.0))
            continue
        cand = [j for j in range(len(r)) if not used[j]]
        j = min(cand, key=lambda j: abs(r[j] - x.conjugate())) if cand else None
        if j is not None:
            used[j] = True
            m = 0.5 * (x + r[j].conjugate())
            out += [m, m.conjugate()]
        else:
            out.append(complex(x.real, 0.0))
    return np.asarray(out, complex)


def sk_fit(f_hz, h, n_zeros: int, n_poles: int, weights=None, iterations: int = 40, tol: float = 1e-12):
    """Sanathanan-Koerner fit; returns ``(zeros, poles, gain)`` in rad/s (poles stable)."""
    f = np.asarray(f_hz, float)
    h = np.asarray(h, complex)
    w = np.ones(len(f)) if weights is None else np.asarray(weights, float)
    s = 2j * np.pi * f
    w0 = float(np.sqrt(np.min(np.abs(s)) * np.max(np.abs(s))))
    x = s / w0
    vn = np.vander(x, n_zeros + 1, increasing=True)            # N = sum n_k x^k
    vd = np.vander(x, n_poles + 1, increasing=True)            # D = x^np + sum_{k<np} d_k x^k
    d_prev = np.ones(len(f), complex)
    coef_d = None
    for _ in range(iterations):
        scale = w / np.abs(d_prev)
        a = np.hstack([vn, -h[:, None] * vd[:, :n_poles]]) * scale[:, None]
        b = h * vd[:, n_poles] * scale
        a_r = np.vstack([a.real, a.imag])
        b_r = np.concatenate([b.real, b.imag])
        norms = np.linalg.norm(a_r, axis=0)
        norms[norms == 0] = 1.0
        sol = np.linalg.lstsq(a_r / norms, b_r, rcond=None)[0] / norms
        cn = sol[: n_zeros + 1]
        cd = np.concatenate([sol[n_zeros + 1:], [1.0]])
        # Reflect unstable poles (a stable fit of a stable plant), keeping |D| on the axis.
        p = np.roots(cd[::-1])
        if np.any(p.real > 0):
            p = np.where(p.real > 0, -p.conjugate(), p)
            cd = np.real(np.poly(p))[::-1]
        d_new = vd @ cd
        if coef_d is not None and np.max(np.abs(cd - coef_d)) <= tol * max(1.0, np.max(np.abs(cd))):
            coef_d = cd
            break
        coef_d, d_prev = cd, d_new
    z = np.roots(cn[::-1]) * w0 if n_zeros else np.zeros(0, complex)
    p = np.roots(coef_d[::-1]) * w0
    k = float(cn[-1]) * w0 ** (n_poles - n_zeros)
    return _real_roots_conj(z), _real_roots_conj(p), k


# ---------------------------------------------------------------------- factored refinement
def _quadratics(roots: np.ndarray) -> tuple[list[tuple[float, float]], list[float]]:
    """Group roots into quadratics (a, b) of s^2 + a s + b (complex pairs, then real pairs) + leftover reals."""
    roots = _real_roots_conj(roots)
    cplx = [r for r in roots if r.imag > 0]
    reals = sorted(float(r.real) for r in roots if r.imag == 0)
    quads = [(-2 * r.real, abs(r) ** 2) for r in cplx]
    while len(reals) >= 2:
        r1, r2 = reals.pop(0), reals.pop(0)
        quads.append((-(r1 + r2), r1 * r2))
    return quads, reals


def _quad_roots(a: float, b: float) -> list[complex]:
    disc = a * a - 4 * b
    if disc >= 0:
        sq = np.sqrt(disc)
        return [complex((-a + sq) / 2), complex((-a - sq) / 2)]
    sq = np.sqrt(-disc)
    return [complex(-a / 2, sq / 2), complex(-a / 2, -sq / 2)]


class _Param:
    """Packs a zpk model into a real vector (see module notes) and back."""

    def __init__(self, zeros, poles, gain):
        self.zq, self.zr = _quadratics(zeros)
        self.pq, self.pr = _quadratics(poles)
        self.sign = 1.0 if gain >= 0 else -1.0
        # Scales so every parameter is O(1).
        self.zs = [max(np.sqrt(abs(b)), 1.0) for _, b in self.zq] + [max(abs(r), 1.0) for r in self.zr]
        self.x0 = self.pack(zeros, poles, gain)

    def pack(self, zeros, poles, gain) -> np.ndarray:
        zq, zr = _quadratics(zeros)
        pq, pr = _quadratics(poles)
        v = []
        i = 0
        for a, b in zq:
            sc = self.zs[i]
            v += [a / sc, b / sc**2]
            i += 1
        for r in zr:
            v.append(r / self.zs[i])
            i += 1
        for a, b in pq:
            v += [np.log(max(a, 1e-12)), np.log(max(b, 1e-12))]
        for r in pr:
            v.append(np.log(max(-r, 1e-12)))
        v.append(np.log(abs(gain)))
        return np.asarray(v, float)

    def unpack(self, v):
        v = list(v)
        zeros, poles = [], []
        i = 0
        for _ in self.zq:
            sc = self.zs[i]
            a, b = v.pop(0) * sc, v.pop(0) * sc**2
            zeros += _quad_roots(a, b)
            i += 1
        for _ in self.zr:
            zeros.append(complex(v.pop(0) * self.zs[i]))
            i += 1
        for _ in self.pq:
            a, b = np.exp(v.pop(0)), np.exp(v.pop(0))
            poles += _quad_roots(a, b)
        for _ in self.pr:
            poles.append(complex(-np.exp(v.pop(0))))
        gain = self.sign * np.exp(v.pop(0))
        return np.asarray(zeros, complex), np.asarray(poles, complex), float(gain)


def _refine(f, h, zeros, poles, gain, weights):
    par = _Param(zeros, poles, gain)

    def resid(v):
        z, p, k = par.unpack(v)
        r = np.log(zpk_response(z, p, k, f) / h) * weights
        return np.concatenate([r.real, r.imag])

    sol = scipy.optimize.least_squares(resid, par.x0, method="trf", x_scale="jac", xtol=1e-15, ftol=1e-15,
                                       gtol=1e-15, max_nfev=4000)
    return par.unpack(sol.x), sol


@dataclasses.dataclass
class FitResult:
    zeros: np.ndarray
    poles: np.ndarray
    gain: float
    max_mag_error_db: float
    max_phase_error_deg: float
    rms_mag_error_db: float
    rms_phase_error_deg: float
    sk_iterations_used: int
    cost: float


def fit_error(f_hz, h_meas, h_model) -> dict:
    ratio = np.asarray(h_model) / np.asarray(h_meas)
    mag = 20 * np.log10(np.abs(ratio))
    ph = np.degrees(np.angle(ratio))
    return {"max_mag_error_db": float(np.max(np.abs(mag))), "max_phase_error_deg": float(np.max(np.abs(ph))),
            "rms_mag_error_db": float(np.sqrt(np.mean(mag**2))), "rms_phase_error_deg": float(np.sqrt(np.mean(ph**2)))}


def identify(f_hz, h, n_zeros: int = 4, n_poles: int = 6, weights=None, sk_iterations: int = 40) -> FitResult:
    """SK iterations then least-squares refinement on log-magnitude and phase; continuous H in."""
    f = np.asarray(f_hz, float)
    h = np.asarray(h, complex)
    w = np.ones(len(f)) if weights is None else np.asarray(weights, float)
    if len(f) < n_zeros + n_poles + 1:
        raise ValueError(f"{len(f)} lines cannot determine {n_zeros + n_poles + 1} parameters")
    z, p, k = sk_fit(f, h, n_zeros, n_poles, w, sk_iterations)
    (z, p, k), sol = _refine(f, h, z, p, k, w)
    err = fit_error(f, h, zpk_response(z, p, k, f))
    return FitResult(zeros=_sort_roots(z), poles=_sort_roots(p), gain=k, sk_iterations_used=sk_iterations,
                     cost=float(sol.cost), **err)


def _sort_roots(r) -> np.ndarray:
    r = np.asarray(r, complex)
    return r[np.lexsort((-r.imag, np.abs(r)))]


def model_from_fit(fit: FitResult, reference_model, name: str):
    """A PlantModel of the fit, with the reference's drive, units and amplifier section (module notes).

    The amplifier poles are the fitted poles nearest the reference's amplifier poles (the format
    requires them to be among the model's poles).
    """
    amp = []
    remaining = list(fit.poles)
    for ap in reference_model.amplifier_poles:
        i = int(np.argmin([abs(q - ap) for q in remaining]))
        amp.append(remaining.pop(i))
    return dataclasses.replace(reference_model, name=name, gain=float(fit.gain), zeros=np.asarray(fit.zeros, complex),
                      poles=np.asarray(fit.poles, complex), amplifier_poles=np.asarray(amp, complex))


def _wn_zeta(r: complex) -> tuple[float, float]:
    wn = abs(r)
    return wn, (-r.real / wn if wn else 0.0)


def match_roots(identified, truth, lightly_damped: float = 0.2) -> list[dict]:
    """Pair each lightly damped complex root (upper half plane) of ``truth`` with the nearest identified one.

    Returns rows with the natural frequencies [Hz], damping ratios and relative errors.
    """
    rows = []
    ident = [r for r in np.asarray(identified, complex) if r.imag > 0]
    for t in np.asarray(truth, complex):
        if t.imag <= 0:
            continue
        wn, zeta = _wn_zeta(t)
        if not 0 < zeta < lightly_damped or not ident:
            continue
        r = min(ident, key=lambda q: abs(q - t))
        wn2, zeta2 = _wn_zeta(r)
        rows.append({"truth_hz": wn / (2 * np.pi), "identified_hz": wn2 / (2 * np.pi), "truth_zeta": zeta,
                     "identified_zeta": zeta2, "frequency_error": wn2 / wn - 1, "damping_error": zeta2 / zeta - 1})
    return rows


def root_table(model, title: str) -> str:
    """Gain, zeros and poles as a table like the paper's Tables 1-2."""
    lines = [title, f"gain k = {model.gain:.4e}", f"{'m,n':>4}  {'zeros (rad/s)':>26}  {'poles (rad/s)':>26}"]

    def fmt(r):
        if abs(r.imag) < 1e-9 * max(1, abs(r)):
            return f"{r.real:.2f}"
        return f"{r.real:.2f} {'+' if r.imag > 0 else '-'} {abs(r.imag):.2f}j"

    for i in range(max(len(model.zeros), len(model.poles))):
        z = fmt(model.zeros[i]) if i < len(model.zeros) else "-"
        p = fmt(model.poles[i]) if i < len(model.poles) else "-"
        lines.append(f"{i + 1:>4}  {z:>26}  {p:>26}")
    return "\n".join(lines)


# ----------------------------------------------------------------------- the command
def fit_measured(est, reference_model, fs, n_zeros, n_poles):
    """ZOH removal with the reference, fit, ZOH removal with the fit, fit again."""
    sigma = np.abs(est.h_std) / np.abs(est.h)
    weights = 1.0 / np.maximum(np.nan_to_num(sigma, nan=1.0, posinf=1.0), 1e-4)
    ref = reference_model
    fit = None
    for _ in range(2):
        h_c = remove_zoh(est.f_hz, est.h, ref, fs)
        fit = identify(est.f_hz, h_c, n_zeros, n_poles, weights)
        ref = model_from_fit(fit, reference_model, "pass")
    return fit, h_c, weights
