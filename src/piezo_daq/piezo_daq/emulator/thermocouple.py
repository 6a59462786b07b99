"""Thermocouple channels of the emulated card: DAQmx's CreateAIThrmcplChan and its volts -> temperature scale.

A PCIe-6361 measures a thermocouple as an AI voltage channel with a thermocouple scale and cold-
junction compensation (CJC). Here the channel's AI input volts (what the backend puts on its
physical channel, after the ADC) become a temperature as DAQmx does it, with the NIST reference
functions (:mod:`~piezo_daq.emulator.thermocouple_nist`):

    t = t_inverse(E_measured + E_forward(t_cjc))

so an input at 0 V reads the cold junction's temperature. The card has no built-in CJC sensor
(``BUILT_IN`` is DAQmx's -200576); a CJC channel (``SCANNABLE_CHANNEL``) is not emulated; the
constant CJC temperature is given in the channel's units, as DAQmx's ``AI.Thrmcpl.CJCVal``.
Beyond the type's range of the NIST inverse polynomials (e.g. an input saturating the ADC) a sample
reads NaN: the emulator's choice, not checked against a card. Pure (numpy and nidaqmx's constants).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
from nidaqmx.constants import CJCSource, TemperatureUnits, ThermocoupleType
from nidaqmx.error_codes import DAQmxErrors

from piezo_daq.emulator.errors import DaqmxStatus
from piezo_daq.emulator.thermocouple_nist import NIST_TYPES, NistType, emf_mv, temperature_c

__all__ = ["Thermocouple", "scale_rows", "thermocouple_channel"]

# Temperature units -> (to degC, from degC)
_UNITS = {
    TemperatureUnits.DEG_C.value: (lambda t: t, lambda c: c, "Deg C"),
    TemperatureUnits.DEG_F.value: (lambda t: (t - 32.0) * 5.0 / 9.0, lambda c: c * 9.0 / 5.0 + 32.0, "Deg F"),
    TemperatureUnits.K.value: (lambda t: t - 273.15, lambda c: c + 273.15, "Kelvins"),
    TemperatureUnits.DEG_R.value: (lambda t: t * 5.0 / 9.0 - 273.15, lambda c: (c + 273.15) * 9.0 / 5.0,
                                   "Deg R"),
}


def _enum_name(enum, value: int) -> str:
    try:
        return enum(value).name
    except ValueError:
        return str(value)


@dataclasses.dataclass(frozen=True)
class Thermocouple:
    """The thermocouple scale of one AI channel: type, units, CJC, and the voltage range it asks of the ADC."""

    tc_type: int  # ThermocoupleType value
    units: int  # TemperatureUnits value
    cjc_source: int  # CJCSource value
    cjc_val: float  # in ``units``
    cjc_channel: str = ""

    @property
    def nist(self) -> NistType:
        return NIST_TYPES[ThermocoupleType(self.tc_type).name]

    def to_c(self, t) -> np.ndarray:
        return _UNITS[self.units][0](np.asarray(t, dtype=np.float64))

    def from_c(self, t_c) -> np.ndarray:
        return _UNITS[self.units][1](t_c)

    @property
    def unit_description(self) -> str:
        """What a DAQmx waveform's ``NI_UnitDescription`` says for these units."""
        return _UNITS[self.units][2]

    @property
    def cjc_emf_mv(self) -> float:
        return float(emf_mv(self.nist, self.to_c(self.cjc_val))[0])

    def volts_for(self, lo: float, hi: float, task_name: str = "") -> tuple[float, float]:
        """The input volts of temperatures ``lo .. hi`` (in ``units``): what selects the AI range."""
        lo_c, hi_c = (float(v) for v in self.to_c([lo, hi]))
        t_lo, t_hi = self.nist.t_range_c
        if lo >= hi or lo_c < t_lo - 1e-9 or hi_c > t_hi + 1e-9:
            raise DaqmxStatus(DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
                              f"Property: AI.Min/AI.Max\nRequested Value: {lo} .. {hi}\n"
                              f"Thermocouple Type: {self.nist.name} ({t_lo} .. {t_hi} deg C)", task_name=task_name)
        e = emf_mv(self.nist, [lo_c, hi_c]) - self.cjc_emf_mv
        return float(e[0]) * 1e-3, float(e[1]) * 1e-3

    def temperature(self, volts: np.ndarray) -> np.ndarray:
        """Measured input volts -> temperature in ``units`` (module notes: the CJC and NaN)."""
        return self.from_c(temperature_c(self.nist, np.asarray(volts) * 1e3 + self.cjc_emf_mv))


def thermocouple_channel(tc_type: int, units: int, cjc_source: int, cjc_val: float, cjc_channel: str,
                         task_name: str) -> Thermocouple:
    """A :class:`Thermocouple` from CreateAIThrmcplChan's fields, or the DAQmx error a PCIe-6361 gives."""
    if units not in _UNITS:
        raise DaqmxStatus(DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
                          f"Property: AI.Temp.Units\nRequested Value: {_enum_name(TemperatureUnits, units)}",
                          task_name=task_name)
    name = _enum_name(ThermocoupleType, tc_type)
    if name not in NIST_TYPES:
        raise DaqmxStatus(DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
                          f"Property: AI.Thrmcpl.Type\nRequested Value: {name}\n"
                          f"[emulator] thermocouple types emulated: {', '.join(sorted(NIST_TYPES))}",
                          task_name=task_name)
    if cjc_source == CJCSource.BUILT_IN.value:  # an X Series card has no CJC sensor of its own
        raise DaqmxStatus(DAQmxErrors.BUILT_IN_CJC_SRC_NOT_SUPPORTED,
                          "Property: AI.Thrmcpl.CJCSrc\nRequested Value: BUILT_IN", task_name=task_name)
    if cjc_source == CJCSource.SCANNABLE_CHANNEL.value:
        if not cjc_channel:
            raise DaqmxStatus(DAQmxErrors.CJC_CHAN_NAME_MUST_BE_SET_WHEN_CJC_SRC_IS_SCANNABLE_CHAN,
                              "Property: AI.Thrmcpl.CJCSrc\nRequested Value: SCANNABLE_CHANNEL", task_name=task_name)
        raise DaqmxStatus(DAQmxErrors.ATTRIBUTE_NOT_SUPPORTED_IN_TASK_CONTEXT,
                          f"Property: AI.Thrmcpl.CJCSrc\nRequested Value: SCANNABLE_CHANNEL ({cjc_channel})\n"
                          "[emulator] a CJC channel is not emulated; use CONSTANT_USER_VALUE.", task_name=task_name)
    if cjc_source != CJCSource.CONSTANT_USER_VALUE.value:
        raise DaqmxStatus(DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
                          f"Property: AI.Thrmcpl.CJCSrc\nRequested Value: {_enum_name(CJCSource, cjc_source)}",
                          task_name=task_name)
    return Thermocouple(tc_type, units, cjc_source, float(cjc_val), cjc_channel)


def scale_rows(data: np.ndarray, chans: Sequence) -> np.ndarray:
    """The rows of thermocouple channels (``chan.thermo``) from volts to their temperature, in place."""
    for row, ch in zip(data, chans, strict=True):
        if getattr(ch, "thermo", None) is not None:
            row[:] = ch.thermo.temperature(row)
    return data
