"""Inversion-based iterative learning control (ILC) for periodic trajectories. Pure numpy.

The feedforward node's ``iterative`` mode keeps a one-period wave table u (amplifier input
[V]) and improves it after each measured iteration, in the frequency domain, on the
harmonics k fs / P of the period P:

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
from pathlib import Path

import numpy as np
from piezo_model.inverse import input_weight, periodic_inverse
from piezo_model.limits import DriveLimits, predict_limits
from piezo_waveform.fades import fade_weight

__all__ = ["InputLimits", "IterativeLearner", "LearningConfig", "LearningStream", "convergence_factor",
           "load_wave_table", "period_statistics", "save_wave_table", "uncertainty_bound"]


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


class _Version:
    __slots__ = ("start", "table", "previous", "fade")

    def __init__(self, start: int, table: np.ndarray, previous: np.ndarray | None, fade: int):
        self.start, self.table, self.previous, self.fade = int(start), table, previous, int(fade)


class LearningStream:
    """The ``iterative`` feedforward on a live stream: desired blocks in, wave-table blocks out.

    - ``push_desired(first, y_d)``: the first complete period of y_d (P contiguous samples, placed
      by index mod P) becomes the reference; until then blocks are held and then answered in
      order. Afterwards every sample n is answered at once with the wave table at n mod P (the
      output is aligned with the trajectory's phase by the sample index; no preview latency).
      A y_d sample differing from the reference (the trajectory changed) restarts the collection
      and the learning (event ``trajectory_changed``).
    - ``push_measured(first, y)``: complete periods [k P, (k + 1) P) of measured_position that
      start at least ``settle_samples`` after the current table took full effect are collected;
      a period with a gap (missing samples, non-finite values) is skipped (event ``period_gap``).
      After ``periods_per_iteration`` periods the learner updates the table; the new table starts
      at the first period boundary not yet sent (the graph's latency only delays it) and is
      cross-faded in over ``crossfade_samples``.

    Events (dicts with ``kind``) are returned for the node's ``/diagnostics``.
    """

    def __init__(self, model, sample_rate_hz: float, period_samples: int, config: LearningConfig | None = None,
                 limits: InputLimits | None = None, inverse_params: dict | None = None, settle_samples: int = 0,
                 periods_per_iteration: int = 2, crossfade_samples: int = 0, initial_u=None,
                 learning_enabled: bool = True, tolerance_um: float = 1e-6):
        if int(period_samples) != period_samples or period_samples < 4:
            raise ValueError(f"period_samples must be an integer >= 4, got {period_samples!r}")
        if periods_per_iteration < 1 or settle_samples < 0 or crossfade_samples < 0:
            raise ValueError("need periods_per_iteration >= 1, settle_samples >= 0, crossfade_samples >= 0")
        self.model, self.fs, self.period_samples = model, float(sample_rate_hz), int(period_samples)
        self.config = config or LearningConfig()
        self.limits, self.inverse_params = limits, inverse_params
        self.settle = int(settle_samples)
        self.m = int(periods_per_iteration)
        self.fade = min(int(crossfade_samples), self.period_samples)
        self.initial_u = None if initial_u is None else np.asarray(initial_u, float)
        if self.initial_u is not None and len(self.initial_u) != self.period_samples:
            raise ValueError(f"initial wave table holds {len(self.initial_u)} samples, "
                             f"the period is {self.period_samples}")
        self.learning_enabled = bool(learning_enabled)
        self.tol = float(tolerance_um)
        self.learner: IterativeLearner | None = None
        self._reset_collection()
        self.next_out = None
        self.periods_skipped = 0
        self.blocks_held = 0

    # ------------------------------------------------------------------ state
    def _reset_collection(self) -> None:
        self.learner = None
        self.y_d = None
        self._collect_first = None
        self._collect = np.zeros(0)
        self._held: list[tuple[int, np.ndarray]] = []
        self.version: _Version | None = None
        self._measure_from = None
        self._periods: list[np.ndarray] = []
        self._mbuf_start = None
        self._mbuf = np.zeros(0)
        self._m_last_end = None

    @property
    def ready(self) -> bool:
        return self.learner is not None

    def set_learning_enabled(self, enabled: bool) -> None:
        """Learn (True) or only replay the current table (False); takes effect at the next period."""
        self.learning_enabled = bool(enabled)
        if self.learner is not None:
            self.learner.set_enabled(self.learning_enabled)

    @property
    def state(self) -> str:
        """collecting, learning, replay or stopped (``piezo_msgs/LearningState.state``)."""
        if self.learner is None:
            return "collecting"
        if self.learner.stopped:
            return "replay" if self.learner.stop_reason == "learning_disabled" else "stopped"
        return "learning"

    @property
    def table(self) -> np.ndarray | None:
        return None if self.learner is None else self.learner.u

    def _start_learning(self) -> list[dict]:
        self.learner = IterativeLearner(self.model, self.fs, self.y_d, self.config, self.limits, self.initial_u,
                                        self.inverse_params)
        if not self.learning_enabled:
            self.learner.set_enabled(False)
        self.version = _Version(-(1 << 62), self.learner.u.copy(), None, 0)
        self._measure_from = None   # set by the first output
        ev = {"kind": "learning_started", **self.learner.summary(),
              "initial_within_limits": self.learner.initial_within_limits}
        return [ev]

    def _table_samples(self, first: int, n: int) -> np.ndarray:
        v = self.version
        idx = np.arange(first, first + n, dtype=np.int64)
        ph = np.mod(idx, self.period_samples)
        out = v.table[ph]
        if v.previous is not None and v.fade > 0:
            w = fade_weight(idx - v.start, v.fade)
            out = w * out + (1 - w) * v.previous[ph]
        return out

    # ---------------------------------------------------------------- desired
    def push_desired(self, first: int, y_d) -> tuple[list[tuple[int, np.ndarray]], list[dict]]:
        """Returns ``(outputs, events)``; outputs are ``(first_sample, u)`` blocks in order."""
        x = np.asarray(y_d, dtype=float).ravel()
        first = int(first)
        events: list[dict] = []
        if self.learner is not None and len(x):
            ref = self.y_d[np.mod(np.arange(first, first + len(x), dtype=np.int64), self.period_samples)]
            bad = ~np.isfinite(x) | (np.abs(np.where(np.isfinite(x), x, 0.0) - ref) > self.tol)
            if np.any(np.isfinite(x) & bad):
                events.append({"kind": "trajectory_changed", "first_sample": first,
                               "detail": "desired_position differs from the learned period: learning restarts"})
                self._reset_collection()
        if self.learner is None:
            if self._collect_first is None or first != self._collect_first + len(self._collect) \
                    or not np.all(np.isfinite(x)):
                self._collect_first, self._collect = first, np.zeros(0)
                if self._held:
                    events.append({"kind": "collection_restarted", "first_sample": first})
                self._held = []
            if np.all(np.isfinite(x)):
                self._collect = np.concatenate([self._collect, x])
            self._held.append((first, x))
            self.blocks_held += 1
            if len(self._collect) < self.period_samples:
                return [], events
            seg = self._collect[: self.period_samples]
            table = np.empty(self.period_samples)
            phase = np.arange(self._collect_first, self._collect_first + self.period_samples)
            table[np.mod(phase, self.period_samples)] = seg
            self.y_d = table
            events += self._start_learning()
            held, self._held = self._held, []
            outs = [(f0, self._table_samples(f0, len(b))) for f0, b in held]
        else:
            outs = [(first, self._table_samples(first, len(x)))] if len(x) else []
        if outs:
            end = outs[-1][0] + len(outs[-1][1])
            if self._measure_from is None:
                self._measure_from = self._boundary(outs[0][0]) + self.settle
            self.next_out = end if self.next_out is None else max(self.next_out, end)
        return outs, events

    def _boundary(self, n: int) -> int:
        return -(-int(n) // self.period_samples) * self.period_samples

    # ---------------------------------------------------------------- measured
    def push_measured(self, first: int, y) -> list[dict]:
        """Feed measured_position; returns events (``iteration`` records, ``period_gap``, ...)."""
        if self.learner is None or self.learner.stopped or self._measure_from is None:
            return []
        y = np.asarray(y, dtype=float).ravel()
        first = int(first)
        events: list[dict] = []
        last, self._m_last_end = self._m_last_end, max(self._m_last_end or first + len(y), first + len(y))
        if last is not None and first > last and first > self._measure_from:
            # Samples [last, first) never came: every period touching them is unusable.
            self.periods_skipped += 1
            events.append({"kind": "period_gap", "first_sample": int(last), "missing": int(first - last),
                           "detail": f"measured_position samples {last}..{first - 1} missing: the periods "
                                     "overlapping them are not used for learning"})
            self._mbuf_start, self._mbuf = None, np.zeros(0)
        elif self._mbuf_start is not None and first != self._mbuf_start + len(self._mbuf):
            self._mbuf_start, self._mbuf = None, np.zeros(0)
        if self._mbuf_start is None:
            start = max(self._boundary(first), self._measure_from)
            start = self._boundary(start)
            if first + len(y) <= start:
                return events
            y = y[start - first:]
            first = start
            self._mbuf_start, self._mbuf = first, np.zeros(0)
        self._mbuf = np.concatenate([self._mbuf, y])
        while len(self._mbuf) >= self.period_samples:
            period, self._mbuf = self._mbuf[: self.period_samples], self._mbuf[self.period_samples:]
            start = self._mbuf_start
            self._mbuf_start += self.period_samples
            if not np.all(np.isfinite(period)):
                self.periods_skipped += 1
                events.append({"kind": "period_gap", "first_sample": int(start),
                               "detail": f"non-finite measured samples in the period starting at {start}"})
                continue
            self._periods.append(period)
            if len(self._periods) >= self.m:
                events += self._iterate()
                break
        return events

    def _iterate(self) -> list[dict]:
        rec = self.learner.update(np.vstack(self._periods))
        self._periods = []
        events = [{"kind": "iteration", **rec}]
        new = self.learner.u
        if not np.array_equal(new, self.version.table):
            start = self._boundary(self.next_out if self.next_out is not None else 0)
            self.version = _Version(start, new.copy(), self.version.table, self.fade)
            self._measure_from = start + self.fade + self.settle
            events[0]["table_start_sample"] = start
        self._mbuf_start, self._mbuf = None, np.zeros(0)
        if self.learner.stopped:
            events.append({"kind": "learning_stopped", "reason": self.learner.stop_reason,
                           "best_iteration": rec.get("best_iteration"), "iterations": self.learner.iteration})
        return events


def save_wave_table(path, u) -> Path:
    """Save one period of the learned input [V] as a 1-D float64 ``.npy`` (sample 0 = index 0 mod P)."""
    path = Path(path).expanduser()
    if path.suffix != ".npy":
        raise ValueError(f"wave table files are .npy, got {str(path)!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.npy")
    np.save(tmp, np.asarray(u, dtype=np.float64).ravel())
    tmp.replace(path)
    return path


def load_wave_table(path, period_samples: int | None = None) -> np.ndarray:
    """Load a wave table saved by :func:`save_wave_table`; check its length against the period."""
    u = np.load(Path(path).expanduser(), allow_pickle=False)
    u = np.asarray(u, dtype=float)
    if u.ndim != 1 or not np.all(np.isfinite(u)):
        raise ValueError(f"wave table {path}: expected a finite 1-D array, got shape {u.shape}")
    if period_samples is not None and len(u) != int(period_samples):
        raise ValueError(f"wave table {path} holds {len(u)} samples, the trajectory's period is {period_samples}")
    return u
