"""What the I/O thread needs of a card: the :class:`DeviceIO` protocol and the :class:`DeviceFault` it raises.

Pure (numpy only): :class:`piezo_daq.daqmx_io.DaqmxDevice` implements the protocol with ``nidaqmx``;
the tests implement it with a fake card.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

__all__ = ["DeviceFault", "DeviceIO"]


class DeviceFault(Exception):
    """The device failed; what to do depends on ``kind``.

    Attributes
    ----------
    kind : str
        ``ao_underflow``, ``ai_overflow``, ``clock_stalled``, ``device_error`` or ``connection_lost``.
    detail : str
        What happened, in words (the DAQmx or gRPC message).
    alive : bool
        The device (its server) still answers: stop and ramp it to zero.
    code : int
        The DAQmx status code, or 0.
    samples_read : int
        For a read: samples per channel that arrived before the failure (they are in the buffer).

    """

    def __init__(self, kind: str, detail: str, alive: bool, code: int = 0, samples_read: int = 0):
        super().__init__(f"{kind}: {detail}")
        self.kind = kind
        self.detail = detail
        self.alive = alive
        self.code = code
        self.samples_read = samples_read


class DeviceIO(Protocol):
    """One AO task and one AI task on its clock (:class:`piezo_daq.daqmx_io.DaqmxDevice`). Raises DeviceFault."""

    rate_hz: float  # the sample clock rate the card really runs

    def start(self, prefill: np.ndarray) -> None:
        """Write ``(n_channels, n)`` volts, arm AI on the AO start trigger, start AO."""

    def write(self, block: np.ndarray) -> None: ...

    def read(self, out: np.ndarray, n: int) -> int:
        """Read ``n`` samples per AI channel into ``out[:, :n]`` (volts): a row per axis' sensor, then the height's."""

    def generated(self) -> int | None:
        """Samples per channel put out since the start (None if unknown)."""

    def stop(self) -> None: ...

    def ramp(self, ramp: np.ndarray) -> None:
        """With the tasks stopped: generate ``ramp`` once (finite) and wait until it is out."""
