"""The learning law of inversion-based iterative learning control (ILC): one period's wave table. Pure numpy.

The feedforward node's ``iterative`` mode keeps a one-period wave table u (amplifier input
[V]; streamed by :class:`~piezo_feedforward.learning_stream.LearningStream`, saved and loaded by
:mod:`~piezo_feedforward.wave_table`) and improves it after each measured iteration, in the frequency domain, on the
harmonics k fs / P of the period P (the trajectory's whole-sample repeat: where fs / f is not an
integer, P spans c cycles of f and the grid fs / P = f / c also holds the bins between the
trajectory's harmonics, learned like the others: the zero-order-held input repeats only every P
samples, so the error may hold them too):

    U_{j+1}(k) = U_j(k) + L(k) E_j(k),     E_j = Y_d - mean over the iteration's periods of Y_j,
    L(k) = rho * G_m*(k) / (|G_m(k)|^2 + R(k))      (R = 0: L = rho / G_m, the model inverse)

with G_m the ZOH-discretised model (the sampled system the DAQ sees). This is the
inversion-based iterative control of Kim & Zou ("A modeling-free inversion-based iterative
feedforward control for piezoactuators", 2008) and Tien, Zou & Devasia ("Iterative control of
dynamics-coupling-caused errors in piezoscanners during high-speed AFM operation", IEEE TCST
13(6), 2005), with the R term of the optimal inverse (paper eq. 8) as regularisation.

Convergence condition (where it comes from)
-------------------------------------------
With the true plant G_t = G_m (1 + D), the error of harmonic k evolves as
E_{j+1} = (1 - a (1 + D)) E_j, a = rho |G_m|^2 / (|G_m|^2 + R) (real, 0 < a <= rho). It converges
for every modelling error |D(k)| <= d(k) iff  |1 - a| + a d(k) < 1  (worst case of the disc
|D| <= d; Tien, Zou & Devasia 2005, Sec. III: the ILC converges where the model's relative error
is below 1 and the gain is small enough). For a <= 1 this is d(k) < 1, with contraction
kappa(k) = 1 - a (1 - d); for 1 < a < 2 it needs a (1 + d) < 2.

d(k) is bounded from a stated model uncertainty (:func:`uncertainty_bound`): the largest
|G_p / G_m - 1| over models G_p whose lightly damped modes and zeros are shifted by up to
``resonance_uncertainty`` in frequency, scaled by ``1/damping_uncertainty .. damping_uncertainty``
in damping, and whose gain is off by up to ``gain_uncertainty`` (the same perturbation family the
simulator's truth uses, :meth:`PlantModel.perturbed`).

- Harmonics with d(k) >= ``max_uncertainty`` (< 1), or above ``max_frequency_hz``, are not learned
  (Q-filter: L = 0): there the sign of the correction is not known, so learning could diverge
  (typically next to the resonance, the anti-resonance of the zeros and the 3 kHz mode).
- Where the requested gain would violate the condition (rho > 1 with d > 2 / rho - 1) the gain of
  that harmonic is limited to a = 1 (kappa = d): :attr:`IterativeLearner.limited`.
- rho must be in (0, 2): outside it no harmonic can satisfy the condition (refused).

Noise: E is the mean over the iteration's periods (sensor noise averages by 1/sqrt(M)) and
rho < 1 averages further over iterations (a first-order filter of the corrections). Only the
learned harmonics (a few dozen of P/2 bins) carry noise into u.

Input limits (Q/R-style): R(f) slows learning where the model is small (its inverse large), and
every update is projected onto the amplifier limits (:class:`InputLimits`): the step is halved
until the new table's predicted peak input, drive voltage and current stay within ``margin`` of
the limits; if no step fits, the table is kept. The learned input therefore never exceeds them.

Stopping: the error in the learned band (Parseval over the learned harmonics, low noise) is
tracked; learning stops when it has not improved by ``min_improvement`` (relative) for
``patience`` iterations, or after ``max_iterations``; the best table measured is kept. An error
above ``divergence_factor`` x the best reverts to the best table and halves the gain.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from piezo_model.inverse import input_weight, periodic_inverse
from piezo_model.limits import DriveLimits, predict_limits

__all__ = ["InputLimits", "IterativeLearner", "LearningConfig", "convergence_factor", "period_statistics",
           "uncertainty_bound"]


@dataclasses.dataclass(frozen=True)
class LearningConfig:
    """Parameters of the learning law (names as the feedforward node declares them, minus ``ilc_``)."""

    learning_gain: float = 0.7          # rho
    max_frequency_hz: float = 2500.0    # Q-filter cutoff: nothing above is learned
    resonance_uncertainty: float = 0.03  # relative, of the lightly damped poles and zeros
    damping_uncertainty: float = 1.6     # factor (>= 1) on their damping ratios
    gain_uncertainty: float = 0.1        # relative, of the DC gain
    max_uncertainty: float = 0.8         # d(k) at or above this: harmonic not learned (< 1)
    measured_response: bool = True       # where the model is too uncertain, learn the trajectory's own
    measured_allowance: float = 0.3      # harmonics from the measured response Y/U (d = noise + this)
    input_weight_r: float = 0.0          # R of the learning operator [(um/V)^2]
    r_corner_hz: float = 0.0
    r_order: int = 2
    min_improvement: float = 0.03
    patience: int = 3
    max_iterations: int = 30
    divergence_factor: float = 1.5
    range_um: float = 4.0

    def __post_init__(self):
        if not (0 < self.learning_gain < 2):
            raise ValueError(f"learning_gain rho must be in (0, 2) (convergence condition |1 - a| + a d < 1 "
                             f"needs 0 < a < 2), got {self.learning_gain!r}")
        if not (0 <= self.max_uncertainty < 1):
            raise ValueError(f"max_uncertainty must be in [0, 1) (convergence needs d < 1), got "
                             f"{self.max_uncertainty!r}")
        if self.max_frequency_hz < 0 or self.resonance_uncertainty < 0 or self.gain_uncertainty < 0:
            raise ValueError("max_frequency_hz, resonance_uncertainty and gain_uncertainty must be >= 0")
        if self.damping_uncertainty < 1:
            raise ValueError(f"damping_uncertainty is a factor >= 1, got {self.damping_uncertainty!r}")
        if self.patience < 1 or self.max_iterations < 0 or self.divergence_factor <= 1 or self.range_um <= 0:
            raise ValueError("need patience >= 1, max_iterations >= 0, divergence_factor > 1, range_um > 0")


@dataclasses.dataclass(frozen=True)
class InputLimits:
    """What the learned table must respect: the hardware side's drive limits, with a margin.

    ``drive`` is what the amplifier (or the DAQ driver) announces on ``drive_limits``
    (:class:`piezo_model.limits.DriveLimits`: gain, rails, current, C_L and the DAQ's input range).
    A table is accepted if its predicted peak input, drive voltage and current are each at most
    ``margin`` times the limit.
    """

    drive: DriveLimits = dataclasses.field(default_factory=DriveLimits)
    margin: float = 0.9

    def check(self, u, sample_rate_hz: float) -> tuple[bool, dict]:
        pred = predict_limits(u, sample_rate_hz, self.drive)
        m, amp = self.margin, self.drive.amplifier
        ok = (pred["peak_input_v"] <= m * self.drive.input_range_v
              and pred["peak_output_v"] <= m * amp.output_voltage_limit_v
              and pred["peak_current_a"] <= m * amp.output_current_limit_a)
        return bool(ok), pred


def uncertainty_bound(model, f_hz, resonance_uncertainty: float, damping_uncertainty: float,
                      gain_uncertainty: float = 0.0, n_grid: int = 9) -> np.ndarray:
    """d(f) = max |G_p(f) / G_m(f) - 1| over the perturbation family (see module notes).

    The family is sampled on a grid (``n_grid`` frequency shifts in +-resonance_uncertainty,
    ``n_grid`` damping factors log-spaced in [1/damping_uncertainty, damping_uncertainty]); the
    gain error enters exactly (|(1 + g) r - 1| is largest at g = +-gain_uncertainty).
    """
    f = np.atleast_1d(np.asarray(f_hz, dtype=float))
    g_m = model.frequency_response(f)
    shifts = np.linspace(-resonance_uncertainty, resonance_uncertainty, n_grid) if resonance_uncertainty else [0.0]
    scales = np.geomspace(1 / damping_uncertainty, damping_uncertainty, n_grid) if damping_uncertainty > 1 else [1.0]
    worst = np.zeros(len(f))
    for s in shifts:
        for d in scales:
            ratio = model.perturbed(resonance_shift=float(s), damping_scale=float(d)).frequency_response(f) / g_m
            for g in {-gain_uncertainty, gain_uncertainty}:
                worst = np.maximum(worst, np.abs((1 + g) * ratio - 1))
    return worst


def convergence_factor(a, d) -> np.ndarray:
    """Worst-case contraction |1 - a| + a d of a harmonic with learning gain a and uncertainty d."""
    a, d = np.asarray(a, float), np.asarray(d, float)
    with np.errstate(invalid="ignore"):
        return np.abs(1 - a) + a * d


def period_statistics(y_d_period, y_periods, range_um: float = 4.0) -> dict:
    """Raw and repeatable rms error of measured periods against one period of y_d, in % of range.

    ``raw``: rms of y - y_d over all periods (sensor noise included: its rms is the floor).
    ``repeatable``: rms of the period-averaged error (noise reduced by sqrt(M)).
    ``repeatable_debiased``: sqrt(max(0, ms(mean error) - s^2 / M)), s^2 the across-period
    variance: an unbiased estimate of the repeatable error power without the noise's share.
    """
    yd = np.asarray(y_d_period, float)
    y = np.atleast_2d(np.asarray(y_periods, float))
    e = y - yd[None, :]
    m = e.shape[0]
    mean = e.mean(axis=0)
    ms = float(np.mean(mean**2))
    s2 = float(np.mean(np.var(e, axis=0, ddof=1))) if m > 1 else 0.0
    pct = 100.0 / range_um
    return {"raw_rms_percent": pct * float(np.sqrt(np.mean(e**2))),
            "repeatable_rms_percent": pct * float(np.sqrt(ms)),
            "repeatable_debiased_percent": pct * float(np.sqrt(max(0.0, ms - s2 / m))) if m > 1 else None,
            "noise_rms_percent": pct * float(np.sqrt(s2)) if m > 1 else None,
            "periods": int(m)}


class IterativeLearner:
    """One period's learned input and its update law (module notes).

    Parameters
    ----------
    model : PlantModel
        G_m (Table 1 / 2 or an identified model).
    sample_rate_hz : float
    y_d_period : array_like
        One period of the desired position [um] (sample 0 = an index that is a multiple of P).
    config : LearningConfig
    limits : InputLimits, optional
        Default: the default amplifier's limits (:class:`piezo_model.limits.DriveLimits`) for the model's drive.
    initial_u : array_like, optional
        Starting table (e.g. a loaded wave table); default the optimal inverse of y_d
        (``inverse_params``: mode and weights of :func:`~piezo_feedforward.inverse.inverse_response`).

    """

    def __init__(self, model, sample_rate_hz: float, y_d_period, config: LearningConfig | None = None,
                 limits: InputLimits | None = None, initial_u=None, inverse_params: dict | None = None):
        self.config = cfg = config or LearningConfig()
        self.model = model
        self.fs = float(sample_rate_hz)
        self.y_d = np.asarray(y_d_period, dtype=float).copy()
        if self.y_d.ndim != 1 or len(self.y_d) < 4 or not np.all(np.isfinite(self.y_d)):
            raise ValueError("y_d_period must be a finite 1-D array of at least 4 samples")
        p = self.period_samples = len(self.y_d)
        self.limits = limits or InputLimits(DriveLimits(drive_quantity=model.drive, gain=model.amplifier_gain))
        f = np.arange(p // 2 + 1) * self.fs / p
        nyq = p // 2 if p % 2 == 0 else None
        in_band = f <= cfg.max_frequency_hz
        if nyq is not None:
            in_band[nyq] = False
        self.f_hz = f
        g = model.zoh_frequency_response(f, self.fs)
        self.uncertainty = np.full(len(f), np.inf)
        self.uncertainty[in_band] = uncertainty_bound(model, f[in_band], cfg.resonance_uncertainty,
                                                      cfg.damping_uncertainty, cfg.gain_uncertainty)
        r = input_weight(f, cfg.input_weight_r, cfg.r_corner_hz, cfg.r_order)
        a = cfg.learning_gain * np.abs(g) ** 2 / (np.abs(g) ** 2 + r)
        self.learned = in_band & (self.uncertainty < cfg.max_uncertainty) & (np.abs(g) > 0)
        viol = self.learned & (convergence_factor(a, self.uncertainty) >= 1.0)
        a = np.where(viol, 1.0, a)
        self.limited = viol
        self.a = np.where(self.learned, a, 0.0)
        self.contraction = np.where(self.learned, convergence_factor(self.a, self.uncertainty), 1.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            self.gain = np.where(self.learned, self.a / g, 0.0)
        self.gain[0] = self.gain[0].real
        # The trajectory's own harmonics the model cannot learn: candidates for the measured response.
        yd_spec = np.abs(np.fft.rfft(self.y_d))
        strong = yd_spec >= 1e-3 * max(float(np.max(yd_spec[1:])) if p > 2 else 0.0, 1e-300)
        strong[0] = False
        self.measured_candidates = (in_band & ~self.learned & strong) if cfg.measured_response \
            else np.zeros(len(f), bool)
        self.measured_learned = np.zeros(len(f), bool)
        self.measured_uncertainty = np.full(len(f), np.inf)
        if initial_u is None:
            params = dict(mode="optimal_inverse")
            params.update(inverse_params or {})
            initial_u = periodic_inverse(model, self.y_d, self.fs, **params)
        u0 = np.asarray(initial_u, dtype=float).ravel()
        if len(u0) != p or not np.all(np.isfinite(u0)):
            raise ValueError(f"initial wave table must hold {p} finite samples, got {len(u0)}")
        self.u = u0.copy()
        ok, pred = self.limits.check(self.u, self.fs)
        self.initial_within_limits = ok
        self.initial_prediction = pred
        self.iteration = 0          # index of the table now in self.u
        self.step_scale = 1.0       # halved on divergence
        self.stopped = cfg.max_iterations == 0
        self.stop_reason = "max_iterations" if self.stopped else ""
        self.best = None            # (band_rms, iteration, u, E)
        self.stall = 0
        self.history: list[dict] = []

    # ----------------------------------------------------------------- control
    def set_enabled(self, enabled: bool) -> None:
        """Disable learning (the table is kept and replayed), or enable it again after a disable.

        A learner that stopped on its own (no improvement, max iterations) stays stopped.
        """
        if not enabled and not self.stopped:
            self.stopped, self.stop_reason = True, "learning_disabled"
        elif enabled and self.stop_reason == "learning_disabled":
            self.stopped, self.stop_reason, self.stall = False, "", 0

    # ----------------------------------------------------------------- info
    @property
    def best_iteration(self) -> int | None:
        """The iteration whose table measured the lowest learned-band error so far (None before any)."""
        return None if self.best is None else int(self.best[1])

    def summary(self) -> dict:
        excluded = self.f_hz[(~self.learned) & (self.f_hz <= self.config.max_frequency_hz)]
        return {"period_samples": self.period_samples, "learned_harmonics": int(self.learned.sum()),
                "measured_harmonics_hz": [round(float(x), 3) for x in self.f_hz[self.measured_candidates]],
                "excluded_harmonics_hz": [round(float(x), 3) for x in excluded[:40]],
                "limited_harmonics": int(self.limited.sum()),
                "max_contraction": float(np.max(self.contraction[self.learned])) if self.learned.any() else None,
                "learning_gain": self.config.learning_gain, "max_frequency_hz": self.config.max_frequency_hz}

    def _band_rms(self, spec: np.ndarray) -> float:
        """Rms [um] of the learned harmonics of a one-period spectrum (Parseval)."""
        p = self.period_samples
        w = np.where(np.arange(len(spec)) == 0, 1.0, 2.0)
        band = self.learned | self.measured_candidates
        return float(np.sqrt(np.sum(w[band] * np.abs(spec[band]) ** 2)) / p)

    def _measured_gain(self, y: np.ndarray, e_spec: np.ndarray) -> np.ndarray:
        """Rho / G_hat on the candidate harmonics, G_hat = Y / U measured (Kim & Zou's MIIC).

        d of the estimate = noise (std of Y's mean over the periods / |Y|) + ``measured_allowance``
        (hysteresis, coupling between harmonics); learned only where d < max_uncertainty.
        """
        cfg = self.config
        p, m = self.period_samples, y.shape[0]
        c = self.measured_candidates
        y_spec = np.fft.rfft(y.mean(axis=0))[c]
        u_spec = np.fft.rfft(self.u)[c]
        if m > 1:
            sigma = np.sqrt(np.mean(np.var(y, axis=0, ddof=1)) * p / m)   # std of a bin of the mean
        else:
            sigma = 0.0
        with np.errstate(divide="ignore", invalid="ignore"):
            g_hat = y_spec / u_spec
            d = sigma / np.abs(y_spec) + cfg.measured_allowance
        ok = np.isfinite(g_hat) & (np.abs(u_spec) > 0) & (d < cfg.max_uncertainty)
        a = np.where(convergence_factor(cfg.learning_gain, d) >= 1.0, 1.0, cfg.learning_gain)
        out = np.zeros(len(self.f_hz), complex)
        idx = np.flatnonzero(c)
        out[idx[ok]] = a[ok] / g_hat[ok]
        self.measured_learned = np.zeros(len(self.f_hz), bool)
        self.measured_learned[idx[ok]] = True
        self.measured_uncertainty = np.full(len(self.f_hz), np.inf)
        self.measured_uncertainty[idx] = d
        return out

    # --------------------------------------------------------------- update
    def update(self, y_periods) -> dict:
        """Take the measured periods of the current table (M x P, aligned to y_d); update the table.

        Returns the iteration record (also appended to :attr:`history`): the statistics of the
        table that was measured, and ``action`` (``updated``, ``limited``, ``reverted``,
        ``stopped``, ``idle``).
        """
        y = np.atleast_2d(np.asarray(y_periods, dtype=float))
        if y.shape[1] != self.period_samples or not np.all(np.isfinite(y)):
            raise ValueError(f"y_periods must be finite rows of {self.period_samples} samples")
        cfg = self.config
        stats = period_statistics(self.y_d, y, cfg.range_um)
        e_mean = self.y_d - y.mean(axis=0)
        spec = np.fft.rfft(e_mean)
        band = self._band_rms(spec)
        rec = {"iteration": self.iteration, **stats, "band_rms_percent": 100 * band / cfg.range_um,
               "step_scale": self.step_scale}
        if self.stopped:
            rec["action"] = "idle"
            self.history.append(rec)
            return rec
        if self.best is None or band < self.best[0]:
            improved = self.best is None or band < self.best[0] * (1 - cfg.min_improvement)
            self.best = (band, self.iteration, self.u.copy(), spec)
            self.stall = 0 if improved else self.stall + 1
        else:
            self.stall += 1
        base_u, base_spec = self.u, spec
        action = "updated"
        if band > cfg.divergence_factor * self.best[0]:
            # Diverging (a harmonic outside the stated uncertainty, or hysteresis): back to the best table.
            self.step_scale *= 0.5
            base_u, base_spec = self.best[2], self.best[3]
            action = "reverted"
        if self.stall >= cfg.patience or self.iteration + 1 > cfg.max_iterations:
            self.stopped = True
            self.stop_reason = "no_improvement" if self.stall >= cfg.patience else "max_iterations"
            self.u = self.best[2].copy()
            rec.update(action="stopped", best_iteration=self.best[1], stop_reason=self.stop_reason)
            self.history.append(rec)
            return rec
        gain = self.gain.copy()
        if self.measured_candidates.any() and action == "updated":
            gain = gain + self._measured_gain(y, spec)
        du = np.fft.irfft(self.step_scale * gain * base_spec, self.period_samples)
        alpha = 1.0
        while alpha >= 1.0 / 256:
            ok, _ = self.limits.check(base_u + alpha * du, self.fs)
            if ok:
                break
            alpha *= 0.5
        if alpha < 1.0 / 256:
            alpha = 0.0
        if alpha < 1.0 and action == "updated":
            action = "limited"
        self.u = base_u + alpha * du
        self.iteration += 1
        rec.update(action=action, step_fraction=alpha)
        self.history.append(rec)
        return rec
