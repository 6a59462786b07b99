"""Device time for the emulated cards: scaled monotonic time (``wall``) or paced by the data (``paced``).

Pure. All devices of a :class:`~piezo_daq.emulator.device.DeviceModel` share one :class:`DeviceTime`;
see :mod:`piezo_daq.emulator.device` for what each mode means to the sample clock.
"""

from __future__ import annotations

import math
import time

__all__ = ["CLOCKS", "DeviceTime"]


CLOCKS = ("wall", "paced")


class DeviceTime:
    """Device time: scaled monotonic time (``wall``) or data-paced (``paced``); can be frozen."""

    def __init__(self, time_scale: float = 1.0, mode: str = "wall"):
        if not time_scale > 0:
            raise ValueError(f"time_scale must be > 0, got {time_scale}")
        if mode not in CLOCKS:
            raise ValueError(f"clock must be one of {CLOCKS}, got {mode!r}")
        self.mode = mode
        self._scale = float(time_scale)
        self._base_wall = time.monotonic()
        self._base_dev = 0.0
        self.frozen = False

    @property
    def paced(self) -> bool:
        return self.mode == "paced"

    @property
    def scale(self) -> float:
        return self._scale

    def now(self) -> float:
        if self.frozen:
            return self._base_dev
        return self._base_dev + (time.monotonic() - self._base_wall) * self._scale

    def _rebase(self) -> None:
        self._base_dev = self.now()
        self._base_wall = time.monotonic()

    def freeze(self) -> None:
        self._rebase()
        self.frozen = True

    def resume(self) -> None:
        self._base_wall = time.monotonic()
        self.frozen = False

    def set_scale(self, scale: float) -> None:
        if not scale > 0:
            raise ValueError(f"time_scale must be > 0, got {scale}")
        self._rebase()
        self._scale = float(scale)

    def wall_until(self, dev_time: float) -> float:
        """Wall seconds until device time reaches ``dev_time`` (inf if frozen)."""
        if self.frozen:
            return math.inf
        return max(0.0, (dev_time - self.now()) / self._scale)
