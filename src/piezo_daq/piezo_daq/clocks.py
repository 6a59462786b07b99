"""The I/O thread's clocks (the host's and the card's, estimated) and the rates a card's timebase makes.

:class:`HostClock` is replaceable in tests; :class:`DeviceClock` estimates the card's clock;
:class:`CardRate` and :func:`exact_rates_near` say which sample rates a card makes exactly.

Pure (no rclpy, no nidaqmx). Every wait of the I/O thread goes through :meth:`HostClock.wait`, so a
test can run the thread on simulated time: its clock advances when the thread waits or the fake card
reads, and the result no longer depends on how loaded the machine is.

A card's sample clock is its timebase f_tb divided by an integer n: it runs f_tb / n, the requested
rate coerced (a PCIe-6361's 100 MHz makes 1e8 / 1587 = 63011.97 Hz of 63000 Hz). A rate is *exact*
when it is a whole number of Hz made by a whole divisor, i.e. a divisor of f_tb in Hz (62500 = 1e8 /
1600): the graph's per-period sample counts and the card's clock then agree.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time

__all__ = ["RATE_TOLERANCE", "CardRate", "DeviceClock", "HostClock", "exact_rates_near"]

#: Relative difference below which two sample rates are the same (what a stream's rate check allows).
RATE_TOLERANCE = 1e-9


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


def exact_rates_near(rate_hz: float, timebase_hz: float) -> tuple[float | None, float | None]:
    """The nearest rates at or below and at or above ``rate_hz`` that a timebase makes exactly.

    Exact: a whole number of Hz that is ``timebase_hz / n`` for a whole ``n`` (module notes), i.e. a
    divisor of the timebase in Hz; for a timebase that is no whole number of Hz, the nearest
    ``timebase_hz / n`` on either side.

    Parameters
    ----------
    rate_hz : float
        The rate asked for [Hz] (> 0).
    timebase_hz : float
        The card's timebase f_tb [Hz] (> 0).

    Returns
    -------
    (float or None, float or None)
        ``(below, above)`` [Hz]: ``rate_hz`` itself on both sides if it is exact; ``above`` is None
        beyond the timebase itself.

    """
    if not (rate_hz > 0 and timebase_hz > 0):
        raise ValueError(f"rate and timebase must be positive, got {rate_hz!r} Hz and {timebase_hz!r} Hz")
    whole = round(timebase_hz)
    if whole != timebase_hz or whole > 10**13:
        n = timebase_hz / rate_hz
        below = timebase_hz / math.ceil(n - RATE_TOLERANCE * n)
        above = timebase_hz / math.floor(n + RATE_TOLERANCE * n) if n >= 1 else None
        return below, above
    # The divisors of the timebase, by trial division up to its square root (1e4 steps for 100 MHz).
    divisors = set()
    for d in range(1, math.isqrt(whole) + 1):
        if whole % d == 0:
            divisors.update((d, whole // d))
    tol = RATE_TOLERANCE * rate_hz
    below = max((float(d) for d in divisors if d <= rate_hz + tol), default=None)
    above = min((float(d) for d in divisors if d >= rate_hz - tol), default=None)
    return below, above


@dataclasses.dataclass(frozen=True)
class CardRate:
    """The rate asked of a card and the rate it makes of it (read back from the task), with its timebase.

    Attributes
    ----------
    requested_hz : float
        ``sample_rate_hz``, what the graph assumes [Hz].
    made_hz : float
        The sample clock the card runs (its timebase over an integer divisor) [Hz].
    timebase_hz : float
        The timebase the clock is divided from [Hz]; 0 if the card did not say (no nearest rates then).

    """

    requested_hz: float
    made_hz: float
    timebase_hz: float = 0.0

    @property
    def matches(self) -> bool:
        """The card makes the requested rate (within :data:`RATE_TOLERANCE`)."""
        return abs(self.made_hz - self.requested_hz) <= RATE_TOLERANCE * self.requested_hz

    @property
    def offset_ppm(self) -> float:
        """How far the card runs from the request [ppm] (+: faster)."""
        return 1e6 * (self.made_hz - self.requested_hz) / self.requested_hz

    @property
    def exact_near(self) -> tuple[float | None, float | None]:
        """The nearest exact rates below and above the requested one (:func:`exact_rates_near`)."""
        if not self.timebase_hz > 0:
            return None, None
        return exact_rates_near(self.requested_hz, self.timebase_hz)

    def describe(self) -> str:
        """Both rates, the offset and the nearest exact rates, in one sentence (empty when they match)."""
        if self.matches:
            return ""
        text = (f"the card cannot make sample_rate_hz {self.requested_hz:.9g} Hz: it runs {self.made_hz:.9g} Hz "
                f"({self.offset_ppm:+.1f} ppm")
        if self.timebase_hz > 0:
            n = round(self.timebase_hz / self.made_hz)
            text += f", its {self.timebase_hz / 1e6:.9g} MHz timebase / {n}"
        text += ")"
        nearest = [f"{r:.9g} Hz" for r in self.exact_near if r is not None]
        if nearest:
            text += f"; the nearest rates it makes exactly: {' and '.join(dict.fromkeys(nearest))}"
        return text

    def refusal(self) -> str:
        """Why ``card_rate: refuse`` refuses this rate, and what to do instead (the driver's and the run layers')."""
        return (f"{self.describe()}. Set sample_rate_hz to a rate it makes exactly for the whole graph, or "
                "daq_driver card_rate: follow to run the whole graph at the card's rate")
