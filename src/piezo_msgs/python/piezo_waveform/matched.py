"""Hold a producer's first messages until its readers are matched (pure: any publisher-like object)."""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable

__all__ = ["MatchedPublisher"]

#: How long a producer waits for its readers before it reports (and, again, every so often).
REPORT_AFTER_S = 2.0
#: How long it holds at most: a reader that has not matched by then is a fault, not start-up.
GIVE_UP_AFTER_S = 10.0


class MatchedPublisher:
    """Holds messages until the publisher has matched ``min_subscribers`` subscriptions.

    Waveform topics are volatile (a restarted node must not be fed stale history), so a block
    published before a subscriber is matched is lost to it. At start-up the graph's entities
    appear in any order; a producer therefore keeps its first blocks (up to ``max_queue``, the
    oldest dropped and counted beyond that) until its own publisher reports enough matched
    readers, then sends them in order. Once open it stays open: a reader that leaves later is
    the reader's business. Call :meth:`flush` from a timer so a short stream is not stranded.

    A hold is never silent nor endless: from ``report_after_s`` after its first held message,
    ``report(text)`` is told what it waits for (every ``report_after_s``), and after
    ``give_up_after_s`` it sends to the readers it has; a reader that matches later sees a gap
    and reports it. ``publisher`` needs ``publish(msg)`` and ``get_subscription_count()`` (an
    rclpy Publisher); ``clock`` gives seconds (monotonic).
    """

    def __init__(self, publisher, min_subscribers: int = 1, max_queue: int = 4096, topic: str = "",
                 report: Callable[[str], None] | None = None, report_after_s: float = REPORT_AFTER_S,
                 give_up_after_s: float = GIVE_UP_AFTER_S, clock: Callable[[], float] = time.monotonic):
        self.publisher = publisher
        self.min_subscribers = int(min_subscribers)
        self.max_queue = int(max_queue)
        self.topic = topic or "its topic"
        self.report = report
        self.report_after_s = float(report_after_s)
        self.give_up_after_s = float(give_up_after_s)
        self.clock = clock
        self.queue: deque = deque()
        self.dropped = 0
        self.gave_up = False
        self.is_open = self.min_subscribers <= 0
        self._held_since: float | None = None
        self._reported_at: float | None = None

    def publish(self, msg) -> None:
        if not self.is_open:
            self.queue.append(msg)
            if len(self.queue) > self.max_queue:
                self.queue.popleft()
                self.dropped += 1
            self.flush()
            return
        self.publisher.publish(msg)

    def flush(self) -> None:
        if not self.is_open:
            have = self.publisher.get_subscription_count()
            if have >= self.min_subscribers:
                self.is_open = True
            elif self.queue:
                self._check_hold(have)
        while self.is_open and self.queue:
            self.publisher.publish(self.queue.popleft())

    def _check_hold(self, have: int) -> None:
        now = self.clock()
        if self._held_since is None:
            self._held_since = now
        held_s = now - self._held_since
        if held_s >= self.give_up_after_s:
            self.is_open = self.gave_up = True
            self._say(f"{self.topic}: {have} of {self.min_subscribers} readers matched after {held_s:.0f} s; "
                      f"sending the {len(self.queue)} held messages to those matched (a reader that matches "
                      "later misses them)")
        elif held_s >= self.report_after_s and (self._reported_at is None
                                                or now - self._reported_at >= self.report_after_s):
            self._reported_at = now
            self._say(f"holding {len(self.queue)} messages of {self.topic} for {held_s:.0f} s: {have} of "
                      f"{self.min_subscribers} readers matched")

    def _say(self, text: str) -> None:
        if self.report is not None:
            self.report(text)
