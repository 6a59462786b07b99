"""Which sample rate a card makes of a requested one, asked of the card itself (pure: no rclpy).

The run layers use it with ``card_rate: follow``: before any node starts they ask the card (the
device and channels the driver is configured for, locally or over gRPC) which rate it will run,
and give every node that rate, so the driver then finds its own rate and starts. The question is a
throwaway pair of tasks made exactly as the driver makes them (:class:`~piezo_daq.daqmx_io.DaqmxDevice`),
read back and cleared: the answer is the rate the driver's own tasks will run, whatever the card's
coercion rule.
"""

from __future__ import annotations

import os

from piezo_daq.clocks import CardRate
from piezo_daq.daqmx_io import DaqmxDevice
from piezo_daq.parameters import DriverSettings, driver_settings

__all__ = ["probe_card_rate", "probe_card_rate_of"]


def probe_card_rate(settings: DriverSettings, connect_timeout_s: float = 2.0) -> CardRate:
    """The rate the card makes of ``settings.sample_rate_hz``: tasks created, timing set, read back, cleared.

    Raises
    ------
    piezo_daq.daqmx_io.ConfigureError
        The card cannot be reached or opened as configured (the reason, as the driver's configure says it).

    """
    device = DaqmxDevice(settings, task_prefix=f"piezo_daq_rate_probe_{os.getpid()}",
                         connect_timeout_s=connect_timeout_s)
    device.open()
    try:
        return CardRate(settings.sample_rate_hz, device.rate_hz, device.timebase_hz)
    finally:
        device.close()


def probe_card_rate_of(values: dict, connect_timeout_s: float = 2.0) -> CardRate:
    """:func:`probe_card_rate` for ``daq_driver`` parameter values (checked first: ValueError with every reason)."""
    return probe_card_rate(driver_settings(values), connect_timeout_s)
