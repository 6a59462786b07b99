"""Emulated piezo drive amplifiers: voltage, classic charge and DC-accurate charge (paper Sec. 2.1).

Each amplifier maps the reference the DAQ writes, ``v_ref`` [V], to what it delivers to
the piezoelectric tube: the voltage across it [V] (voltage mode, Table 1) or the charge
``q_LC`` flowing through the transducer [C] (charge modes, Fig. 1 and Table 2). The model
is a linear part, discretised by zero-order hold (the DAQ holds each sample), followed by
the amplifier's output limits (voltage swing and output current):

==========================  =========================================================  =====
``drive_mode``              linear part (continuous)                                    out
==========================  =========================================================  =====
``voltage``                 g * prod(-p_i) / prod(s - p_i),  Table 1 amplifier poles     V
``charge``                  C_s * s / (s + 1/(R_L C_L)) * L(s)            (eq. 2)        C
``charge_dc_accurate``      C_s * (s + 1/(C_s R_s)) / (s + 1/(R_L C_L)) * L(s)  (eq. 4)  C
==========================  =========================================================  =====

``L(s)`` is the charge amplifier's own control loop with unity DC gain, ``L(0) = 1``: the
Table 2 pole pair that Table 1 does not share (eq. 1 holds "within the bandwidth of the
control loop"). The DC-accurate amplifier with ``C_s R_s = C_L R_L`` is eq. 5, ``q_LC/v_ref = C_s``.

Every class processes blocks with carried state, so a stream of blocks gives the one-shot
result bit for bit, and its output satisfies the limits for any input whatsoever (NaN, Inf,
1e300): non-finite samples are replaced by the last finite input before the filter, the
filter's input is bounded, and the limiter output never leaves the admissible set.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING

import numpy as np
import scipy.signal
from piezo_waveform.filters import BlockFilter
from piezo_waveform.hold import hold_last_finite

from piezo_model.drives import DRIVE_MODES, model_for_drive
from piezo_model.limits import AmplifierLimits
from piezo_model.limits import positive_finite as _positive_finite
from piezo_model.lti import PlantModel, load_model, zoh_sos, zpk_transfer_function
from piezo_model.stop_ramp import raised_cosine_to_zero, stop_ramp_samples

if TYPE_CHECKING:
    import control

__all__ = [
    "DRIVE_MODES",
    "TABLE1_AMPLIFIER_POLES_RAD_S",
    "TABLE2_LOOP_POLES_RAD_S",
    "BlockStats",
    "VoltageAmplifier",
    "ChargeAmplifier",
    "DCAccurateChargeAmplifier",
    "from_model",
    "make_amplifier",
]

#: Table 1 poles that belong to the voltage amplifier (not shared with Table 2) [rad/s].
TABLE1_AMPLIFIER_POLES_RAD_S = (-9666.62 + 0j, -30669.86 + 0j)
#: Table 2 pole pair of the charge amplifier's control loop (not shared with Table 1) [rad/s].
TABLE2_LOOP_POLES_RAD_S = (-13533.10 + 3091.28j, -13533.10 - 3091.28j)

#: Default bound on the filter's input |v_ref| [V]: ten times a real DAQ's +-10 V (a plausible
#: range), small enough that the filter state stays finite and recovers at once when the input is
#: sane again (the amplifier's ``input_limit_v`` parameter).
DEFAULT_INPUT_LIMIT_V = 100.0


@dataclasses.dataclass(frozen=True)
class BlockStats:
    """What the input sanitiser and the output limiter did to one block.

    Attributes
    ----------
    n_samples : int
        Samples in the block.
    voltage_clipped : int
        Samples whose linear output exceeded the voltage limit (+-V_lim, or +-C_L V_lim
        in charge modes) and were clamped.
    current_clipped : int
        Samples moved by the current (slew-rate) limit.
    nonfinite_replaced : int
        NaN/Inf input samples replaced by the last finite input (0 before any).
    input_clipped : int
        Input samples beyond +-``input_limit_v`` clamped before the filter.

    """

    n_samples: int = 0
    voltage_clipped: int = 0
    current_clipped: int = 0
    nonfinite_replaced: int = 0
    input_clipped: int = 0

    def __add__(self, other: BlockStats) -> BlockStats:
        return BlockStats(*(a + b for a, b in zip(dataclasses.astuple(self), dataclasses.astuple(other))))

    @property
    def any_limited(self) -> bool:
        """True if any sample was altered."""
        return bool(self.voltage_clipped or self.current_clipped or self.nonfinite_replaced or self.input_clipped)


def _steps(x: np.ndarray, prev: float) -> np.ndarray:
    """``np.diff(x, prepend=prev)``: the same subtractions, without diff's per-call argument handling."""
    d = np.empty(len(x))
    if len(x):
        d[0] = x[0] - prev
        np.subtract(x[1:], x[:-1], out=d[1:])
    return d


def _slew_limit(target: np.ndarray, prev: float, step_max: float) -> tuple[np.ndarray, int]:
    """y[k] = y[k-1] + clip(target[k] - y[k-1], -step_max, step_max), y[-1] = ``prev``.

    ``target`` and ``prev`` lie in [-L, L], and each output lies between its predecessor and
    its target, so |y| <= L and |diff(y)| <= step_max hold together at every sample.
    Vectorised where the target is followed exactly; per sample only while it is not.
    The result does not depend on how the signal is split into blocks.
    """
    n = len(target)
    y = np.empty(n)
    n_limited = 0
    i = 0
    while i < n:
        d = _steps(target[i:], prev)
        bad = np.flatnonzero(np.abs(d) > step_max)
        if bad.size == 0:
            y[i:] = target[i:]
            break
        j = i + int(bad[0])
        y[i:j] = target[i:j]
        if j > i:
            prev = float(target[j - 1])
        while j < n:
            t = float(target[j])
            if abs(t - prev) <= step_max:
                break
            # Exact prev +- step_max lies strictly between prev and t, and t is a float, so
            # the rounded sum cannot pass t: |y| <= L survives rounding.
            prev = prev + step_max if t > prev else prev - step_max
            y[j] = prev
            n_limited += 1
            j += 1
        i = j
    return y, n_limited


class _Amplifier:
    """Common machinery: sanitise -> ZOH filter -> voltage clamp -> slew limit.

    Subclasses set the continuous zero-pole-gain of the linear part and the output
    limit / per-sample step in output units.
    """

    drive_mode: str = ""
    output_unit: str = ""
    output_quantity: str = ""
    input_unit: str = "V"

    def _setup(self, zeros, poles, gain: float, limits: AmplifierLimits | None, sample_rate_hz: float,
               output_limit: float, slew_per_s: float, input_limit_v: float) -> None:
        self.sample_rate_hz = _positive_finite(sample_rate_hz, "sample_rate_hz", "the DAQ sample rate")
        self.limits = limits
        self.input_limit_v = _positive_finite(input_limit_v, "input_limit_v", "bounds the filter state")
        self.zeros = np.asarray(zeros, complex)
        self.poles = np.asarray(poles, complex)
        self.gain = float(gain)
        if np.any(self.poles.real >= 0):
            raise ValueError(f"{type(self).__name__}: every pole must be stable, got {self.poles}")
        #: Output bound in output units: V_lim [V] or C_L V_lim [C].
        self.output_limit = float(output_limit)
        #: Largest output change per sample: I_lim / C_L * dt [V] or I_lim * dt [C].
        self.slew_limit_per_sample = float(slew_per_s) / self.sample_rate_hz
        self.sos = zoh_sos(self.zeros, self.poles, self.gain, self.sample_rate_hz)
        self._filter = BlockFilter(self.sos)
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Back to rest: filter state zero, last output 0, last finite input 0."""
        self._filter.reset(0.0)
        self._last_finite_input = 0.0
        self._last_output = 0.0
        self._ramp_plan = None  # a stop ramp in progress: (start, n, last value, next sample)

    @property
    def last_output(self) -> float:
        """The most recent output sample (0 after :meth:`reset`)."""
        return self._last_output

    # ------------------------------------------------------------- processing
    def process(self, block) -> tuple[np.ndarray, BlockStats]:
        """Run one block of ``v_ref`` [V] through the amplifier.

        Parameters
        ----------
        block : array_like, shape (n,)
            Reference voltage samples; any float values, NaN and Inf included.

        Returns
        -------
        output : ndarray, shape (n,)
            Output in :attr:`output_unit`, finite, with |output| <= :attr:`output_limit`
            and |output[k] - output[k-1]| <= :attr:`slew_limit_per_sample` (also across
            blocks and from rest).
        stats : BlockStats

        """
        x = np.asarray(block, dtype=float)
        if x.ndim != 1:
            raise ValueError(f"block must be one-dimensional, got shape {x.shape}")
        n = len(x)
        if n == 0:
            return np.zeros(0), BlockStats()
        # Hold the last finite input through NaN/Inf so neither reaches the filter state.
        x, n_nonfinite, self._last_finite_input = hold_last_finite(x, self._last_finite_input)
        # Bound the filter input: 1e300 would overflow the recursion to Inf and stay there.
        n_input = int(np.count_nonzero(np.abs(x) > self.input_limit_v))
        if n_input:
            x = np.clip(x, -self.input_limit_v, self.input_limit_v)
        u = self._filter.process(x)
        # Clamp to the rails first, then slew toward the clamped target from a previous
        # output that is already inside them: both limits hold at every sample.
        lim = self.output_limit
        n_volt = int(np.count_nonzero(np.abs(u) > lim))
        target = np.clip(u, -lim, lim) if n_volt else u
        y, n_slew = _slew_limit(target, self._last_output, self.slew_limit_per_sample)
        self._last_output = float(y[-1])
        self._ramp_plan = None
        return y, BlockStats(n, n_volt, n_slew, n_nonfinite, n_input)

    def ramp_to_zero(self, n_samples: int, n_max: int | None = None) -> np.ndarray:
        """A raised cosine from :attr:`last_output` to exactly 0 (:mod:`piezo_model.stop_ramp`).

        Used on every stop. The ramp lasts ``n_samples``, lengthened where the slew limit needs
        more, so its steps stay within the slew limit and its value and slope are continuous at
        both ends (from a still drive). A ramp longer than ``n_max`` comes in pieces: this call
        returns its first ``n_max`` samples and the next call continues the same cosine (unless
        :meth:`process` or :meth:`reset` ran in between). Empty if the output is already 0.
        The filter is put back at rest (the reference is gone), so a later :meth:`process`
        starts from rest, slewing from where the ramp ended.

        Parameters
        ----------
        n_samples : int
            Wanted ramp length [samples], >= 1 (``stop_ramp_s`` times the sample rate).
        n_max : int, optional
            Most samples to return now, >= 1 (default: the whole ramp).

        """
        n_samples = int(n_samples)
        if n_samples < 1 or (n_max is not None and int(n_max) < 1):
            raise ValueError("n_samples and n_max must be >= 1")
        self._filter.reset(0.0)
        self._last_finite_input = 0.0
        y0 = self._last_output
        plan = self._ramp_plan
        if plan is None or plan[2] != y0:
            if y0 == 0.0:
                return np.zeros(0)
            n = stop_ramp_samples(y0, n_samples, self.slew_limit_per_sample)
            plan = (y0, n, y0, 1)  # start value, length, value last put out, next sample
        start, n, _, k = plan
        count = n - k + 1 if n_max is None else min(int(n_max), n - k + 1)
        ramp = raised_cosine_to_zero(start, n, first=k, count=count)
        self._last_output = float(ramp[-1])
        self._ramp_plan = (start, n, self._last_output, k + count) if k + count <= n else None
        return ramp

    # ------------------------------------------------------------ linear part
    def transfer_function(self) -> control.TransferFunction:
        """The continuous linear part (before limits) as a python-control object, [out]/V."""
        return zpk_transfer_function(self.zeros, self.poles, self.gain)

    def frequency_response(self, f_hz) -> np.ndarray:
        """Continuous linear part at s = j 2 pi f, from the factored form."""
        s = 2j * np.pi * np.atleast_1d(np.asarray(f_hz, dtype=float))
        return (self.gain * np.prod(s[:, None] - self.zeros[None, :], axis=1)
                / np.prod(s[:, None] - self.poles[None, :], axis=1))

    def zoh_frequency_response(self, f_hz) -> np.ndarray:
        """Discrete (ZOH) linear part at z = exp(j 2 pi f / fs), as simulated."""
        w = 2 * np.pi * np.atleast_1d(np.asarray(f_hz, dtype=float)) / self.sample_rate_hz
        return scipy.signal.sosfreqz(self.sos, worN=w)[1]

    def dc_gain(self) -> float:
        """Linear part at s = 0 [out/V]."""
        return float(np.real(self.frequency_response(0.0)[0]))


class VoltageAmplifier(_Amplifier):
    """Voltage amplifier: ``v_ref`` [V] -> voltage across the piezo [V] (Table 1 drive).

    Linear part ``g * prod(-p_i) / prod(s - p_i)``: the static gain g with the amplifier's
    own bandwidth, the two real Table 1 poles not shared with Table 2 (-9666.62 and
    -30669.86 rad/s, 1.5 and 4.9 kHz). Identical to ``load_model('table1_voltage').split()[0]``.
    Then |v| <= V_lim and |dv/dt| <= I_lim / C_L.

    Parameters
    ----------
    gain_v_per_v : float
        g, static gain [V/V]. Default 20 (Table 1 model file).
    poles_rad_s : sequence of complex
        Amplifier poles [rad/s]. Default Table 1's.
    limits : AmplifierLimits, optional
        Default ``AmplifierLimits()``.
    sample_rate_hz : float
        DAQ sample rate (ZOH period 1/fs). Required.
    input_limit_v : float
        Bound on |v_ref| ahead of the filter.

    """

    drive_mode = "voltage"
    output_unit = "V"
    output_quantity = "voltage"

    def __init__(self, gain_v_per_v: float = 20.0, poles_rad_s=TABLE1_AMPLIFIER_POLES_RAD_S,
                 limits: AmplifierLimits | None = None, *, sample_rate_hz: float,
                 input_limit_v: float = DEFAULT_INPUT_LIMIT_V):
        limits = AmplifierLimits() if limits is None else limits
        self.gain_v_per_v = _positive_finite(gain_v_per_v, "gain_v_per_v", "an amplifier's static gain")
        poles = np.asarray(poles_rad_s, complex)
        # Same expression as PlantModel.split(), so the sos agrees to the last bit.
        k = self.gain_v_per_v * float(np.real(np.prod(-poles))) if len(poles) else self.gain_v_per_v
        self._setup([], poles, k, limits, sample_rate_hz, limits.output_voltage_limit_v,
                    limits.slew_rate_limit_v_per_s, input_limit_v)

    @classmethod
    def from_model(cls, model: PlantModel, sample_rate_hz: float, limits: AmplifierLimits | None = None,
                   **params) -> VoltageAmplifier:
        """From a voltage-drive PlantModel (whole, or its ``split()[0]``)."""
        amp = _amplifier_part(model, "voltage")
        return cls(gain_v_per_v=amp.amplifier_gain, poles_rad_s=amp.poles, limits=limits,
                   sample_rate_hz=sample_rate_hz, **params)


class _ChargeBase(_Amplifier):
    output_unit = "C"
    output_quantity = "charge"

    def _charge_params(self, sense_capacitance_f, load_capacitance_f, load_resistance_ohm, loop_poles_rad_s,
                       limits):
        limits = AmplifierLimits() if limits is None else limits
        if load_capacitance_f is None:
            load_capacitance_f = limits.load_capacitance_f
        self.sense_capacitance_f = _positive_finite(sense_capacitance_f, "sense_capacitance_f", "C_s of eq. 1")
        self.load_capacitance_f = _positive_finite(load_capacitance_f, "load_capacitance_f", "C_L of eq. 2")
        self.load_resistance_ohm = _positive_finite(load_resistance_ohm, "load_resistance_ohm", "R_L of eq. 2")
        if not math.isclose(self.load_capacitance_f, limits.load_capacitance_f, rel_tol=1e-12):
            # One physical piezo: the C_L of eq. 2 is the C_L that turns I_lim into a slew rate.
            raise ValueError(f"load_capacitance_f {self.load_capacitance_f} differs from "
                             f"limits.load_capacitance_f {limits.load_capacitance_f}: they are the same C_L")
        self.loop_poles_rad_s = np.asarray(loop_poles_rad_s, complex)
        #: R_L C_L [s]: time constant of the leakage high-pass of eq. 2.
        self.load_time_constant_s = self.load_resistance_ohm * self.load_capacitance_f
        # Loop dynamics L(s) with L(0) = 1 (eq. 1 holds within the loop's bandwidth).
        loop_k = float(np.real(np.prod(-self.loop_poles_rad_s))) if len(self.loop_poles_rad_s) else 1.0
        return limits, loop_k

    @property
    def corner_frequency_hz(self) -> float:
        """1 / (2 pi R_L C_L): corner of the leakage high-pass of eq. 2 [Hz]."""
        return 1.0 / (2 * math.pi * self.load_time_constant_s)


class ChargeAmplifier(_ChargeBase):
    """Classic charge amplifier, Fig. 1(a): ``v_ref`` [V] -> charge q_LC [C], eqs. 1-2.

    ``q_LC/v_ref = C_s * s / (s + 1/(R_L C_L)) * L(s)``: eq. 2 (the leakage R_L of the
    piezo makes a high-pass with corner 1/(2 pi R_L C_L)) times the control loop L(s),
    L(0) = 1. A constant v_ref gives q_LC that decays with time constant R_L C_L (drift).
    Then |q_LC| <= C_L V_lim and |dq_LC/dt| <= I_lim (nominal-capacitance limits).

    Parameters
    ----------
    sense_capacitance_f : float
        C_s [F] = gain in C/V (eq. 1). Default 6.2e-7 (Table 2 model file).
    load_capacitance_f : float, optional
        C_L [F]. Default: ``limits.load_capacitance_f`` (15 nF); must equal it if given.
    load_resistance_ohm : float
        R_L [ohm], the parasitic leakage of Fig. 1(a). Default 10 Mohm, so R_L C_L = 0.15 s
        and the corner is 1.06 Hz: the visible low-frequency drift of a real one.
    loop_poles_rad_s : sequence of complex
        Poles of the amplifier's control loop [rad/s]. Default Table 2's pair.
    limits : AmplifierLimits, optional
    sample_rate_hz : float
        Required.
    input_limit_v : float

    """

    drive_mode = "charge"

    def __init__(self, sense_capacitance_f: float = 6.2e-7, load_capacitance_f: float | None = None,
                 load_resistance_ohm: float = 10e6, loop_poles_rad_s=TABLE2_LOOP_POLES_RAD_S,
                 limits: AmplifierLimits | None = None, *, sample_rate_hz: float,
                 input_limit_v: float = DEFAULT_INPUT_LIMIT_V):
        limits, loop_k = self._charge_params(sense_capacitance_f, load_capacitance_f, load_resistance_ohm,
                                             loop_poles_rad_s, limits)
        poles = np.concatenate([self.loop_poles_rad_s, [-1.0 / self.load_time_constant_s]])
        self._setup([0.0], poles, self.sense_capacitance_f * loop_k, limits, sample_rate_hz,
                    limits.charge_limit_c, limits.output_current_limit_a, input_limit_v)

    @classmethod
    def from_model(cls, model: PlantModel, sample_rate_hz: float, limits: AmplifierLimits | None = None,
                   **params) -> ChargeAmplifier:
        """From a charge-drive PlantModel: C_s = its amplifier gain, L(s) = its amplifier poles."""
        amp = _amplifier_part(model, "charge")
        return cls(sense_capacitance_f=amp.amplifier_gain, loop_poles_rad_s=amp.poles, limits=limits,
                   sample_rate_hz=sample_rate_hz, **params)


class DCAccurateChargeAmplifier(_ChargeBase):
    """DC-accurate grounded-load charge amplifier, Fig. 1(b): ``v_ref`` [V] -> q_LC [C], eqs. 3-5.

    ``q_L/v_ref = C_s (s + 1/(C_s R_s)) / s`` (eq. 3) times the leakage high-pass of eq. 2
    gives (eq. 4)

        q_LC/v_ref = C_s (s + 1/(C_s R_s)) / (s + 1/(R_L C_L)) * L(s),

    with the loop dynamics L(s), L(0) = 1. R_s is set by
    ``C_s R_s = C_L R_L (1 + time_constant_mismatch)``: with mismatch 0 the zero cancels the
    pole and q_LC/v_ref = C_s L(s), flat at low frequency (eq. 5); otherwise the
    low-frequency (DC) gain is

        q_LC/v_ref (0) = C_s * R_L C_L / (C_s R_s) = C_s / (1 + m),

    approached above the corner 1/(2 pi C_L R_L) by C_s again: a step of size
    C_s m/(1 + m) * v_ref in gain across ~1 Hz.

    Parameters
    ----------
    sense_capacitance_f, load_capacitance_f, load_resistance_ohm, loop_poles_rad_s, limits
        As :class:`ChargeAmplifier`.
    time_constant_mismatch : float
        m, relative error of C_s R_s against C_L R_L, > -1. Default 0 (matched, eq. 5).
    sample_rate_hz : float
        Required.
    input_limit_v : float

    """

    drive_mode = "charge_dc_accurate"

    def __init__(self, sense_capacitance_f: float = 6.2e-7, load_capacitance_f: float | None = None,
                 load_resistance_ohm: float = 10e6, time_constant_mismatch: float = 0.0,
                 loop_poles_rad_s=TABLE2_LOOP_POLES_RAD_S, limits: AmplifierLimits | None = None, *,
                 sample_rate_hz: float, input_limit_v: float = DEFAULT_INPUT_LIMIT_V):
        limits, loop_k = self._charge_params(sense_capacitance_f, load_capacitance_f, load_resistance_ohm,
                                             loop_poles_rad_s, limits)
        m = float(time_constant_mismatch)
        if not (math.isfinite(m) and m > -1.0):
            raise ValueError(f"time_constant_mismatch must be finite and > -1 (R_s > 0), got {m!r}")
        self.time_constant_mismatch = m
        #: R_s [ohm] from C_s R_s = C_L R_L (1 + m).
        self.sense_resistance_ohm = self.load_time_constant_s * (1.0 + m) / self.sense_capacitance_f
        zero = -1.0 / (self.load_time_constant_s * (1.0 + m))  # -1/(C_s R_s)
        pole = -1.0 / self.load_time_constant_s                # -1/(R_L C_L)
        if m == 0.0:
            # Exact cancellation (eq. 5): no pole-zero pair left for the ZOH to blur.
            zeros, poles = [], self.loop_poles_rad_s
        else:
            zeros, poles = [zero], np.concatenate([self.loop_poles_rad_s, [pole]])
        self._setup(zeros, poles, self.sense_capacitance_f * loop_k, limits, sample_rate_hz,
                    limits.charge_limit_c, limits.output_current_limit_a, input_limit_v)

    @property
    def low_frequency_gain_c_per_v(self) -> float:
        """C_s * R_L C_L / (C_s R_s) = C_s / (1 + m) [C/V]: the gain at DC (eq. 4 at s = 0)."""
        return self.sense_capacitance_f * self.load_time_constant_s / (
            self.sense_capacitance_f * self.sense_resistance_ohm)

    @classmethod
    def from_model(cls, model: PlantModel, sample_rate_hz: float, limits: AmplifierLimits | None = None,
                   **params) -> DCAccurateChargeAmplifier:
        """From a charge-drive PlantModel (Table 2 was measured with this amplifier)."""
        amp = _amplifier_part(model, "charge")
        return cls(sense_capacitance_f=amp.amplifier_gain, loop_poles_rad_s=amp.poles, limits=limits,
                   sample_rate_hz=sample_rate_hz, **params)


_CLASSES = {"voltage": VoltageAmplifier, "charge": ChargeAmplifier, "charge_dc_accurate": DCAccurateChargeAmplifier}


def _amplifier_part(model: PlantModel, drive: str) -> PlantModel:
    if not isinstance(model, PlantModel):
        raise TypeError(f"model must be a PlantModel, got {type(model).__name__}")
    if model.drive != drive:
        raise ValueError(f"model {model.name!r} was measured with {model.drive} drive; this amplifier needs a "
                         f"{drive}-drive model (its amplifier gain is in {'V/V' if drive == 'voltage' else 'C/V'})")
    already_split = len(model.zeros) == 0 and len(model.poles) == len(model.amplifier_poles) and np.allclose(
        np.sort_complex(model.poles), np.sort_complex(model.amplifier_poles))
    return model if already_split else model.split()[0]


def _check_mode(drive_mode: str) -> type:
    try:
        return _CLASSES[drive_mode]
    except KeyError:
        raise ValueError(f"drive_mode must be one of {DRIVE_MODES}, got {drive_mode!r}") from None


def from_model(model: PlantModel, drive_mode: str, sample_rate_hz: float, limits: AmplifierLimits | None = None,
               **params) -> _Amplifier:
    """Amplifier of ``drive_mode`` from the amplifier part of a PlantModel (``model.split()[0]``).

    ``params`` go to the class (e.g. ``load_resistance_ohm``, ``time_constant_mismatch``).
    """
    return _check_mode(drive_mode).from_model(model, sample_rate_hz, limits, **params)


def make_amplifier(drive_mode: str, model: PlantModel | str | None = None, sample_rate_hz: float = None,
                   limits: AmplifierLimits | None = None, **params) -> _Amplifier:
    """Build the amplifier for ``drive_mode`` ('voltage', 'charge', 'charge_dc_accurate').

    ``model`` is a PlantModel, the name/path of a model file, or None for the paper's table
    of that drive (Table 1 for voltage, Table 2 for both charge modes).
    """
    _check_mode(drive_mode)
    if sample_rate_hz is None:
        raise ValueError("sample_rate_hz is required")
    if model is None:
        model = model_for_drive(drive_mode)
    if isinstance(model, str):
        model = load_model(model)
    return from_model(model, drive_mode, sample_rate_hz, limits, **params)
