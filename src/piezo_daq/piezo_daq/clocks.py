"""The I/O thread's two clocks: the host's (:class:`HostClock`, replaceable in tests) and the card's, estimated.

Pure (no rclpy, no nidaqmx). Every wait of the I/O thread goes through :meth:`HostClock.wait`, so a
test can run the thread on simulated time: its clock advances when the thread waits or the fake card
reads, and the result no longer depends on how loaded the machine is.
"""

from __future__ import annotations

import threading
import time

__all__ = ["DeviceClock", "HostClock"]


class HostClock:
    """Monotonic host time [s], and waiting on a condition for at most some seconds of it."""

    def now(self) -> float:
        return time.monotonic()

    def wait(self, cond: threading.Condition, timeout_s: float) -> None:
        """Wait on ``cond`` (held by the caller) until notified or ``timeout_s`` passed."""
        cond.wait(timeout_s)


class DeviceClock:
    """Where the card's sample clock is, estimated from the host's clock: a lower bound, re-anchored by reads.

    A read that returned data up to tick ``t_k`` at time ``t`` proves the clock was at least there; between
    reads the estimate advances at the nominal rate. The estimate never runs behind a proven position,
    so a deadline computed from it is early rather than late.
    """

    def __init__(self, rate_hz: float):
        self.rate = float(rate_hz)
        self.tick = 0.0
        self.t = 0.0

    def started(self, tick: int, t: float) -> None:
        self.tick, self.t = float(tick), float(t)

    def estimate(self, t: float) -> float:
        return self.tick + (t - self.t) * self.rate

    def observed(self, tick: int, t: float) -> None:
        if tick > self.estimate(t):
            self.tick, self.t = float(tick), float(t)

    def time_of(self, tick: float) -> float:
        return self.t + (tick - self.tick) / self.rate
