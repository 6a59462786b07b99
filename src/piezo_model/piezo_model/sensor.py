"""Inductive position sensor (Kaman SMU 9000-15N, paper Sec. 3.1) with ADC.

position [um] -> + white Gaussian noise -> optional first-order low-pass -> ADC -> measured [um]
"""

from __future__ import annotations

import math

import numpy as np
from piezo_waveform.filters import BlockFilter

from piezo_model.lti import zoh_sos

__all__ = ["InductiveSensor"]


class InductiveSensor:
    """Noise, bandwidth and quantisation of the tip-position measurement.

    Parameters
    ----------
    noise_rms_um : float
        rms of the additive white Gaussian noise [um]. Default 0.02 um, 0.5 % of the
        4 um operating range: an *assumption* for a Kaman SMU 9000 at full bandwidth
        (the paper gives no noise figure).
    bandwidth_hz : float
        -3 dB frequency of a first-order low-pass on signal + noise; 0 disables it
        (default). Tables 1 and 2 were measured through this sensor, so its response
        is already in the models; enable it only to study an extra sensor pole.
    adc_bits : int
        ADC resolution; 0 disables quantisation. Default 16.
    adc_full_scale_um : float
        The ADC spans +-full scale [um]; readings clip there. Default 10 um.
    seed : int or None
        Seed of the noise Generator. Noise is drawn block by block from one
        ``numpy.random.Generator``, so a streamed run equals the one-shot run bit for bit.
    sample_rate_hz : float, optional
        fs; needed only when ``bandwidth_hz > 0`` (ZOH discretisation of the low-pass).

    """

    def __init__(self, noise_rms_um: float = 0.02, bandwidth_hz: float = 0.0, adc_bits: int = 16,
                 adc_full_scale_um: float = 10.0, seed: int | None = 0, sample_rate_hz: float | None = None):
        self.noise_rms_um = float(noise_rms_um)
        self.bandwidth_hz = float(bandwidth_hz)
        self.adc_full_scale_um = float(adc_full_scale_um)
        if not math.isfinite(self.noise_rms_um) or self.noise_rms_um < 0:
            raise ValueError(f"noise_rms_um must be finite and >= 0, got {noise_rms_um}")
        if not math.isfinite(self.bandwidth_hz) or self.bandwidth_hz < 0:
            raise ValueError(f"bandwidth_hz must be finite and >= 0 (0 disables the low-pass), got {bandwidth_hz}")
        if isinstance(adc_bits, bool) or int(adc_bits) != adc_bits or not 0 <= int(adc_bits) <= 32:
            raise ValueError(f"adc_bits must be an integer in 0..32 (0 disables the ADC), got {adc_bits}")
        self.adc_bits = int(adc_bits)
        if self.adc_bits and (not math.isfinite(self.adc_full_scale_um) or self.adc_full_scale_um <= 0):
            raise ValueError(f"adc_full_scale_um must be finite and positive, got {adc_full_scale_um}")
        self.sample_rate_hz = None if sample_rate_hz is None else float(sample_rate_hz)
        self._lowpass = None
        if self.bandwidth_hz > 0:
            fs = self.sample_rate_hz
            if fs is None or not math.isfinite(fs) or fs <= 0:
                raise ValueError("sample_rate_hz must be given (finite, positive) when bandwidth_hz > 0")
            if self.bandwidth_hz >= fs / 2:
                raise ValueError(f"bandwidth_hz ({self.bandwidth_hz}) must be below Nyquist ({fs / 2})")
            w_c = 2 * math.pi * self.bandwidth_hz
            self._lowpass = BlockFilter(zoh_sos([], [-w_c], w_c, fs))  # w_c / (s + w_c), unity DC gain
        self.seed = seed
        self.reset()

    @property
    def quantisation_step_um(self) -> float:
        """LSB = 2 * full scale / 2**bits [um] (0 without ADC)."""
        return 2.0 * self.adc_full_scale_um / 2**self.adc_bits if self.adc_bits else 0.0

    def reset(self) -> None:
        """Re-seed the noise and put the low-pass at rest."""
        self._rng = np.random.default_rng(self.seed)
        if self._lowpass is not None:
            self._lowpass.reset()

    def process(self, position_um) -> np.ndarray:
        """True position block [um] -> measured position block [um]."""
        y = np.array(position_um, dtype=float, ndmin=1)
        if y.ndim != 1:
            raise ValueError(f"position block must be 1-D, got shape {y.shape}")
        if self.noise_rms_um > 0:
            y = y + self.noise_rms_um * self._rng.standard_normal(y.size)
        if self._lowpass is not None:
            y = self._lowpass.process(y)
        if self.adc_bits:
            step = self.quantisation_step_um
            half = 2 ** (self.adc_bits - 1)
            # Mid-tread two's-complement codes -2^(b-1) .. 2^(b-1) - 1: clip at full scale.
            y = np.clip(np.round(y / step), -half, half - 1) * step
        return y
