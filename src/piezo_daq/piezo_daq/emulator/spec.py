"""The emulated cards' description and what is wired behind their connectors: :class:`DeviceSpec` and backends.

Pure (numpy and nidaqmx's constants). A :class:`Backend` maps the AO volts of a device to its AI
volts, tick for tick (:class:`LoopbackBackend` here; the amplifier and tube in
:mod:`piezo_daq.emulator.plant`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np
from nidaqmx.constants import BusType, ProductCategory, TerminalConfiguration

__all__ = ["Backend", "DeviceSpec", "LoopbackBackend", "pcie_6361"]


# ------------------------------------------------------------------------------------ configuration
@dataclasses.dataclass(frozen=True)
class DeviceSpec:
    """Static description of one emulated card (defaults: a PCIe-6361 X Series multifunction card)."""

    name: str = "Dev1"
    product_type: str = "PCIe-6361"
    product_num: int = 0x7435
    serial_num: int = 0x01F2A3B4
    product_category: ProductCategory = ProductCategory.X_SERIES_DAQ
    bus_type: BusType = BusType.PCIE
    is_simulated: bool = False
    n_ao: int = 2
    n_ai: int = 16
    ao_range: tuple[float, float] = (-10.0, 10.0)
    ai_ranges: tuple[tuple[float, float], ...] = ((-10.0, 10.0), (-5.0, 5.0), (-2.0, 2.0), (-1.0, 1.0),
                                                   (-0.5, 0.5), (-0.2, 0.2), (-0.1, 0.1))
    ao_bits: int = 16
    ai_bits: int = 16
    ao_max_rate: float = 2.86e6
    ao_min_rate: float = 0.0
    ai_max_single_chan_rate: float = 2.0e6
    ai_max_multi_chan_rate: float = 1.0e6  # aggregate over the channels of one task
    ai_min_rate: float = 0.0
    ai_term_cfgs: tuple[TerminalConfiguration, ...] = (TerminalConfiguration.RSE, TerminalConfiguration.NRSE,
                                                       TerminalConfiguration.DIFF)
    ai_default_term_cfg: TerminalConfiguration = TerminalConfiguration.RSE
    timebase_hz: float = 100e6  # sample clock rates are coerced to timebase / integer; 0: any rate exactly
    ao_onboard_buf: int = 8191
    ai_onboard_buf: int = 2047
    quantize: bool = True  # AO to the DAC's and AI to the ADC's resolution

    def ao_channel_names(self) -> list[str]:
        return [f"{self.name}/ao{i}" for i in range(self.n_ao)]

    def ai_channel_names(self) -> list[str]:
        return [f"{self.name}/ai{i}" for i in range(self.n_ai)]

    def terminals(self) -> list[str]:
        d = self.name
        return [f"/{d}/ao/SampleClock", f"/{d}/ao/StartTrigger", f"/{d}/ai/SampleClock", f"/{d}/ai/StartTrigger",
                f"/{d}/20MHzTimebase", f"/{d}/100MHzTimebase"] + [f"/{d}/PFI{i}" for i in range(16)]


def pcie_6361(name: str = "Dev1", **overrides: Any) -> DeviceSpec:
    """A PCIe-6361-like card: 2 AO (+-10 V, 16 bit, 2.86 MS/s) and 16 AI (+-10 V .. +-0.1 V, 16 bit)."""
    return DeviceSpec(name=name, **overrides)


@runtime_checkable
class Backend(Protocol):
    """What sits between a device's AO and AI connectors.

    ``process`` receives the volts of *all* AO channels of the device (shape ``(n_ao, n)``, ticks
    ``[k, k+n)``; channels that are not generating hold their last value) and returns the volts at
    *all* AI channels for the same ticks, shape ``(n_ai, n)``. AI at tick ``i`` may depend on AO up to
    tick ``i-1`` only. Calls arrive in tick order while a generation runs. Optional hooks:
    ``start(rate_hz)`` when a hardware-timed AO generation starts, and ``observe(held_ao, n)`` for AI
    samples taken while no AO generation runs (AI on its own clock: the plant is not stepped).
    """

    def process(self, ao_volts: np.ndarray) -> np.ndarray: ...


class LoopbackBackend:
    """AI channel ``i`` = AO channel ``wiring[i]`` delayed by one sample, plus optional noise.

    By default AI i is wired to AO i for ``i < n_ao``; unwired AI channels read 0 V (+ noise).
    """

    def __init__(self, n_ao: int = 2, n_ai: int = 16, *, wiring: Mapping[int, int] | None = None,
                 noise_std: float = 0.0, seed: int | None = 0):
        self.n_ao = n_ao
        self.n_ai = n_ai
        self.wiring = dict(wiring) if wiring is not None else {i: i for i in range(min(n_ao, n_ai))}
        self.noise_std = float(noise_std)
        self._rng = np.random.default_rng(seed)
        self._last = np.zeros(n_ao)

    def process(self, ao_volts: np.ndarray) -> np.ndarray:
        ao = np.asarray(ao_volts, dtype=np.float64)
        n = ao.shape[1]
        delayed = np.empty_like(ao)
        if n:
            delayed[:, 0] = self._last
            delayed[:, 1:] = ao[:, :-1]
            self._last = ao[:, -1].copy()
        out = np.zeros((self.n_ai, n))
        for ai, ao_idx in self.wiring.items():
            out[ai] = delayed[ao_idx]
        if self.noise_std > 0.0:
            out += self._rng.normal(0.0, self.noise_std, out.shape)
        return out
