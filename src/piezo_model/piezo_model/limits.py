"""What the amplifier can put out, and what an amplifier input asks of it (paper Sec. 2.1).

:class:`AmplifierLimits` are the physical limits of the drive amplifier (rails, output current,
the piezo's capacitance C_L). :class:`DriveLimits` adds how ``amplifier_input`` [V] reaches the
piezo (the drive quantity and the amplifier's gain) and the input range the DAQ can write: it is
what the hardware side (the amplifier emulation or a DAQ driver) announces, and what the
feedforward's saturation check and the iterative learning respect. The amplifier enforces its
limits whatever arrives; these functions only predict.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

__all__ = ["AmplifierLimits", "DriveLimits", "predict_limits", "stream_peaks"]


def positive_finite(value, name: str, why: str) -> float:
    """``value`` as a float, or ValueError naming ``name`` unless it is finite and > 0."""
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be finite and > 0 ({why}), got {value!r}")
    return value


@dataclasses.dataclass(frozen=True)
class AmplifierLimits:
    """Output limits of the amplifier driving the piezo tube.

    Parameters
    ----------
    output_voltage_limit_v : float
        V_lim: the output swing is +-V_lim [V]. Default 300 V, a high-voltage tube-scanner
        amplifier's rail (+-200 to +-400 V drivers are common; a 0.5 mm PZT wall takes
        +-300 V, 0.6 kV/mm, well below depoling): enough for the exact inverse of the
        +-2 um triangle at every Table 3 frequency (it peaks at 270 V at 150 Hz).
    output_current_limit_a : float
        I_lim: peak output current [A]. Default 0.1 A (100 mA), typical of such drivers.
    load_capacitance_f : float
        C_L: capacitance of the piezo load [F] (eq. 2). Default 15 nF, a sectored tube
        electrode of a few cm to 10 cm length.

    Notes
    -----
    Into the capacitive load the current limit is a slew-rate limit,
    |dv/dt| <= I_lim / C_L (6.7 V/us with the defaults). Charge-driven modes apply the
    same two physical limits in charge units on the nominal capacitance C_L:
    |q_LC| <= C_L V_lim and |dq_LC/dt| <= I_lim (the real voltage differs by the piezo's
    nonlinearity, which this linear emulator does not model).

    """

    output_voltage_limit_v: float = 300.0
    output_current_limit_a: float = 0.1
    load_capacitance_f: float = 15e-9

    def __post_init__(self):
        # Limits must be real numbers: an infinite or non-positive limit would leave the
        # guarantee "output bounded for any input" empty or unsatisfiable.
        for name, why in (("output_voltage_limit_v", "a real amplifier has finite rails"),
                          ("output_current_limit_a", "a real amplifier has a finite current limit"),
                          ("load_capacitance_f", "the piezo is a positive capacitance")):
            object.__setattr__(self, name, positive_finite(getattr(self, name), name, why))

    @property
    def slew_rate_limit_v_per_s(self) -> float:
        """I_lim / C_L [V/s]: the fastest voltage change the current limit allows."""
        return self.output_current_limit_a / self.load_capacitance_f

    @property
    def charge_limit_c(self) -> float:
        """C_L V_lim [C]: the charge that puts V_lim across the nominal capacitance."""
        return self.load_capacitance_f * self.output_voltage_limit_v


@dataclasses.dataclass(frozen=True)
class DriveLimits:
    """How ``amplifier_input`` reaches the piezo, and the limits on the way.

    Parameters
    ----------
    drive_quantity : {'voltage', 'charge'}
        What the amplifier delivers: the voltage across the piezo (gain in V/V) or the charge
        into it (gain C_s in C/V, eq. 5).
    gain : float
        Static gain from ``amplifier_input`` [V] to the drive [V or C].
    amplifier : AmplifierLimits
        Rails, current limit and C_L.
    input_range_v : float
        Largest |amplifier_input| the DAQ can write [V] (its AO range); ``inf`` when the input
        has no range of its own (the emulated amplifier).

    """

    drive_quantity: str = "voltage"
    gain: float = 20.0
    amplifier: AmplifierLimits = dataclasses.field(default_factory=AmplifierLimits)
    input_range_v: float = math.inf

    def __post_init__(self):
        if self.drive_quantity not in ("voltage", "charge"):
            raise ValueError(f"drive_quantity must be 'voltage' or 'charge', got {self.drive_quantity!r}")
        object.__setattr__(self, "gain", positive_finite(self.gain, "gain", "the amplifier's static gain"))
        if not (self.input_range_v > 0):
            raise ValueError(f"input_range_v must be > 0 (inf: none), got {self.input_range_v!r}")

    @property
    def drive_unit(self) -> str:
        return "V" if self.drive_quantity == "voltage" else "C"


def _drive_spectra(spec_u, limits: DriveLimits):
    """Spectra of the piezo voltage v and charge q for an input spectrum (q = C_L v)."""
    c_l, g = limits.amplifier.load_capacitance_f, limits.gain
    if limits.drive_quantity == "voltage":
        spec_v = g * spec_u
        return spec_v, c_l * spec_v
    spec_q = g * spec_u
    return spec_q / c_l, spec_q


def stream_peaks(u, sample_rate_hz: float, limits: DriveLimits) -> dict:
    """Peak drive quantities of a stretch of streamed amplifier input u [V] (not one period).

    Time domain: v = g u (voltage drive) or q = g u (charge drive, v = q / C_L), and the current
    i = C_L dv/dt or dq/dt from first differences of the samples, what the amplifier is asked for
    from one sample to the next. :func:`predict_limits` is for whole periods: on an arbitrary
    stretch its spectral derivative would read the jump between the stretch's two ends as a step
    and report a current the stream never asks for.

    Returns
    -------
    dict
        ``peak_input_v``, ``peak_output_v``, ``peak_current_a``, ``peak_slew_v_per_s``,
        ``input_exceeded``, ``voltage_exceeded``, ``current_exceeded`` and ``warning`` (empty
        string if within limits).

    """
    u = np.asarray(u, dtype=float).ravel()
    if len(u) < 2:
        raise ValueError("u must hold at least two samples")
    amp = limits.amplifier
    c_l, g = amp.load_capacitance_f, limits.gain
    peak_u = float(np.max(np.abs(u)))
    peak_du = float(np.max(np.abs(np.diff(u)))) * sample_rate_hz   # [V/s] of the input
    if limits.drive_quantity == "voltage":
        peak_v, slew = g * peak_u, g * peak_du
        current = c_l * slew
    else:
        peak_v, slew = g * peak_u / c_l, g * peak_du / c_l
        current = g * peak_du
    result = {"peak_input_v": peak_u, "peak_output_v": peak_v, "peak_current_a": current, "peak_slew_v_per_s": slew,
              "input_exceeded": peak_u > limits.input_range_v, "voltage_exceeded": peak_v > amp.output_voltage_limit_v,
              "current_exceeded": current > amp.output_current_limit_a}
    parts = []
    if result["input_exceeded"]:
        parts.append(f"input peak {peak_u:.4g} V > DAQ range {limits.input_range_v:.4g} V")
    if result["voltage_exceeded"]:
        parts.append(f"peak {peak_v:.4g} V > limit {amp.output_voltage_limit_v:.4g} V")
    if result["current_exceeded"]:
        parts.append(f"peak {current:.4g} A > limit {amp.output_current_limit_a:.4g} A")
    result["warning"] = f"{limits.drive_quantity} drive saturates: " + ", ".join(parts) if parts else ""
    return result


def predict_limits(u, sample_rate_hz: float, limits: DriveLimits) -> dict:
    """Peak drive quantities of an input u [V] (one period, periodic), and which harmonic saturates.

    The amplifier turns u into the piezo voltage v = g u (voltage drive, g in V/V) or the charge
    q = g u (charge drive, g = C_s in C/V, v = q / C_L). The current is i = C_L dv/dt (voltage
    drive) or dq/dt (charge drive); derivatives are spectral (exact for the periodic, band-limited
    signal the amplifier reconstructs).

    Parameters
    ----------
    u : array_like
        One period of amplifier input [V].
    sample_rate_hz : float
        fs [Hz] of u.
    limits : DriveLimits
        Gain, drive quantity and limits.

    Returns
    -------
    dict
        ``peak_input_v``, ``peak_output_v``, ``peak_charge_c``, ``peak_slew_v_per_s``,
        ``peak_current_a``, ``input_exceeded``, ``voltage_exceeded``, ``current_exceeded``,
        ``saturating_frequency_hz`` (lowest harmonic whose own amplitude exceeds the violated
        limit, else the largest contributor; None if within limits), ``saturating_quantity`` and
        ``warning`` (empty string if within limits).

    """
    u = np.asarray(u, dtype=float).ravel()
    if len(u) < 2:
        raise ValueError("u must hold at least two samples (one period)")
    n = len(u)
    amp = limits.amplifier
    f = np.arange(n // 2 + 1) * (sample_rate_hz / n)
    spec_u = np.fft.rfft(u)
    jw = 2j * np.pi * f
    if n % 2 == 0:
        jw[-1] = 0.0  # the Nyquist bin has no defined derivative for a real signal
    one_sided = np.full(len(f), 2.0 / n)  # harmonic amplitude = 2 |X_k| / n ...
    one_sided[0] = 1.0 / n                 # ... except DC (and Nyquist)
    if n % 2 == 0:
        one_sided[-1] = 1.0 / n
    spec_v, spec_q = _drive_spectra(spec_u, limits)
    spec_i = jw * spec_q

    def peak(spec):
        return float(np.max(np.abs(np.fft.irfft(spec, n))))

    result = {
        "peak_input_v": float(np.max(np.abs(u))),
        "peak_output_v": peak(spec_v),
        "peak_charge_c": peak(spec_q),
        "peak_slew_v_per_s": peak(jw * spec_v),
        "peak_current_a": peak(spec_i),
    }
    result["input_exceeded"] = result["peak_input_v"] > limits.input_range_v
    result["voltage_exceeded"] = result["peak_output_v"] > amp.output_voltage_limit_v
    result["current_exceeded"] = result["peak_current_a"] > amp.output_current_limit_a
    result["saturating_frequency_hz"] = None
    result["saturating_quantity"] = None
    messages = []
    for exceeded, spec, limit, name, unit in (
            (result["input_exceeded"], spec_u, limits.input_range_v, "input", "V"),
            (result["voltage_exceeded"], spec_v, amp.output_voltage_limit_v, "voltage", "V"),
            (result["current_exceeded"], spec_i, amp.output_current_limit_a, "current", "A")):
        if not exceeded:
            continue
        amplitude = np.abs(spec) * one_sided
        over = np.nonzero(amplitude > limit)[0]
        k = int(over[0]) if len(over) else int(np.argmax(amplitude))
        if result["saturating_frequency_hz"] is None or f[k] < result["saturating_frequency_hz"]:
            result["saturating_frequency_hz"] = float(f[k])
            result["saturating_quantity"] = name
        peak_value = {"input": result["peak_input_v"], "voltage": result["peak_output_v"],
                      "current": result["peak_current_a"]}[name]
        how = "alone exceeds the limit" if len(over) else "is the largest contributor"
        messages.append(f"{limits.drive_quantity} drive saturates in {name}: peak {peak_value:.4g} {unit} > limit "
                        f"{limit:.4g} {unit}; the {f[k]:.6g} Hz harmonic ({amplitude[k]:.4g} {unit}) {how}")
    result["warning"] = "; ".join(messages)
    return result
