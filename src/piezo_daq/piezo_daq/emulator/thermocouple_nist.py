"""NIST ITS-90 thermocouple reference functions for types J, K and T: emf from temperature and back.

Source: the NIST ITS-90 Thermocouple Database (NIST Standard Reference Database 60), after NIST
Monograph 175 (Burns et al., 1993): the reference functions E(t) and the inverse polynomials t(E),
reference junction at 0 degC, E in mV, t in degC. The coefficients below are the published ones,
range by range. The inverse polynomials' stated error against E(t) is up to 0.04-0.06 degC;
:func:`temperature_c` refines their result with Newton steps on E(t), so that it inverts the
reference function itself (a 0 mV difference to the cold junction gives back its temperature
exactly). Pure (numpy).
"""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["NIST_TYPES", "NistType", "emf_mv", "seebeck_mv_per_c", "temperature_c"]


@dataclasses.dataclass(frozen=True)
class NistType:
    """One thermocouple type: forward ranges (upper degC, c_i), inverse ranges (upper mV, d_i), limits."""

    name: str
    forward: tuple[tuple[float, tuple[float, ...]], ...]  # (upper t of the range in degC, c_0..c_n)
    inverse: tuple[tuple[float, tuple[float, ...]], ...]  # (upper E of the range in mV, d_0..d_n)
    t_range_c: tuple[float, float]  # where the inverse polynomials hold
    e_range_mv: tuple[float, float]
    exp_term: tuple[float, float, float] | None = None  # type K above 0 degC: a0 exp(a1 (t - a2)^2)


_K = NistType(
    "K",
    forward=(
        (0.0, (0.0, 0.394501280250e-01, 0.236223735980e-04, -0.328589067840e-06, -0.499048287770e-08,
               -0.675090591730e-10, -0.574103274280e-12, -0.310888728940e-14, -0.104516093650e-16,
               -0.198892668780e-19, -0.163226974860e-22)),
        (1372.0, (-0.176004136860e-01, 0.389212049750e-01, 0.185587700320e-04, -0.994575928740e-07,
                  0.318409457190e-09, -0.560728448890e-12, 0.560750590590e-15, -0.320207200030e-18,
                  0.971511471520e-22, -0.121047212750e-25)),
    ),
    inverse=(
        (0.0, (0.0, 2.5173462e01, -1.1662878e00, -1.0833638e00, -8.9773540e-01, -3.7342377e-01,
               -8.6632643e-02, -1.0450598e-02, -5.1920577e-04)),
        (20.644, (0.0, 2.508355e01, 7.860106e-02, -2.503131e-01, 8.315270e-02, -1.228034e-02, 9.804036e-04,
                  -4.413030e-05, 1.057734e-06, -1.052755e-08)),
        (54.886, (-1.318058e02, 4.830222e01, -1.646031e00, 5.464731e-02, -9.650715e-04, 8.802193e-06,
                  -3.110810e-08)),
    ),
    t_range_c=(-200.0, 1372.0),
    e_range_mv=(-5.891, 54.886),
    exp_term=(0.118597600000e00, -0.118343200000e-03, 0.126968600000e03),
)

_J = NistType(
    "J",
    forward=(
        (760.0, (0.0, 0.503811878150e-01, 0.304758369300e-04, -0.856810657200e-07, 0.132281952950e-09,
                 -0.170529583370e-12, 0.209480906970e-15, -0.125383953360e-18, 0.156317256970e-22)),
        (1200.0, (0.296456256810e03, -0.149761277860e01, 0.317871039240e-02, -0.318476867010e-05,
                  0.157208190040e-08, -0.306913690560e-12)),
    ),
    inverse=(
        (0.0, (0.0, 1.9528268e01, -1.2286185e00, -1.0752178e00, -5.9086933e-01, -1.7256713e-01,
               -2.8131513e-02, -2.3963370e-03, -8.3823321e-05)),
        (42.919, (0.0, 1.978425e01, -2.001204e-01, 1.036969e-02, -2.549687e-04, 3.585153e-06, -5.344285e-08,
                  5.099890e-10)),
        (69.553, (-3.11358187e03, 3.00543684e02, -9.94773230e00, 1.70276630e-01, -1.43033468e-03,
                  4.73886084e-06)),
    ),
    t_range_c=(-210.0, 1200.0),
    e_range_mv=(-8.095, 69.553),
)

_T = NistType(
    "T",
    forward=(
        (0.0, (0.0, 0.387481063640e-01, 0.441944343470e-04, 0.118443231050e-06, 0.200329735540e-07,
               0.901380195590e-09, 0.226511565930e-10, 0.360711542050e-12, 0.384939398830e-14,
               0.282135219250e-16, 0.142515947790e-18, 0.487686622860e-21, 0.107955392700e-23,
               0.139450270620e-26, 0.797951539270e-30)),
        (400.0, (0.0, 0.387481063640e-01, 0.332922278800e-04, 0.206182434040e-06, -0.218822568460e-08,
                 0.109968809280e-10, -0.308157587720e-13, 0.454791352900e-16, -0.275129016730e-19)),
    ),
    inverse=(
        (0.0, (0.0, 2.5949192e01, -2.1316967e-01, 7.9018692e-01, 4.2527777e-01, 1.3304473e-01, 2.0241446e-02,
               1.2668171e-03)),
        (20.872, (0.0, 2.592800e01, -7.602961e-01, 4.637791e-02, -2.165394e-03, 6.048144e-05, -7.293422e-07)),
    ),
    t_range_c=(-200.0, 400.0),
    e_range_mv=(-5.603, 20.872),
)

#: The types with reference functions here, by their letter.
NIST_TYPES: dict[str, NistType] = {t.name: t for t in (_J, _K, _T)}


def _piecewise(x: np.ndarray, ranges, derivative: bool = False) -> np.ndarray:
    """Each x through the polynomial (or its derivative) of the first range whose upper bound it does not exceed."""
    out = np.empty_like(x)
    lower = -np.inf
    for i, (upper, coeffs) in enumerate(ranges):
        sel = (x > lower) & ((x <= upper) | (i == len(ranges) - 1))
        c = np.polynomial.polynomial.polyder(coeffs) if derivative else coeffs
        out[sel] = np.polynomial.polynomial.polyval(x[sel], c)
        lower = upper
    return out


def emf_mv(tc: NistType, t_c) -> np.ndarray:
    """E(t): the emf in mV of a ``tc`` thermocouple at ``t_c`` degC against a reference junction at 0 degC."""
    t = np.atleast_1d(np.asarray(t_c, dtype=np.float64))
    e = _piecewise(t, tc.forward)
    if tc.exp_term is not None:
        a0, a1, a2 = tc.exp_term
        hot = t > 0.0
        e[hot] += a0 * np.exp(a1 * (t[hot] - a2) ** 2)
    return e


def seebeck_mv_per_c(tc: NistType, t_c) -> np.ndarray:
    """dE/dt in mV/degC at ``t_c`` degC (the derivative of the reference function)."""
    t = np.atleast_1d(np.asarray(t_c, dtype=np.float64))
    s = _piecewise(t, tc.forward, derivative=True)
    if tc.exp_term is not None:
        a0, a1, a2 = tc.exp_term
        hot = t > 0.0
        s[hot] += a0 * np.exp(a1 * (t[hot] - a2) ** 2) * 2.0 * a1 * (t[hot] - a2)
    return s


def temperature_c(tc: NistType, e_mv, newton_steps: int = 3) -> np.ndarray:
    """t(E) in degC: the inverse polynomials, refined by Newton steps on E(t); NaN outside the type's range."""
    e = np.atleast_1d(np.asarray(e_mv, dtype=np.float64))
    t = _piecewise(e, tc.inverse)
    for _ in range(newton_steps):  # the polynomial is within 0.06 degC: each step squares the error
        t -= (emf_mv(tc, t) - e) / seebeck_mv_per_c(tc, t)
    lo, hi = tc.e_range_mv
    slack = 5e-4  # the ranges are published to 1 uV: E(t) at their end temperatures may lie just outside
    t[(e < lo - slack) | (e > hi + slack) | ~np.isfinite(e)] = np.nan
    return t
