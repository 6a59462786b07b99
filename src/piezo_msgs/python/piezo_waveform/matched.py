"""Hold a producer's first messages until its readers are matched (pure: any publisher-like object)."""

from __future__ import annotations

from collections import deque

__all__ = ["MatchedPublisher"]


class MatchedPublisher:
    """Holds messages until the publisher has matched ``min_subscribers`` subscriptions.

    Waveform topics are volatile (a restarted node must not be fed stale history), so a block
    published before a subscriber is matched is lost to it. At start-up the graph's entities
    appear in any order; a producer therefore keeps its first blocks (up to ``max_queue``, the
    oldest dropped and counted beyond that) until its own publisher reports enough matched
    readers, then sends them in order. Once open it stays open: a reader that leaves later is
    the reader's business. Call :meth:`flush` from a timer so a short stream is not stranded.

    ``publisher`` needs ``publish(msg)`` and ``get_subscription_count()`` (an rclpy Publisher).
    """

    def __init__(self, publisher, min_subscribers: int = 1, max_queue: int = 4096):
        self.publisher = publisher
        self.min_subscribers = int(min_subscribers)
        self.max_queue = int(max_queue)
        self.queue: deque = deque()
        self.dropped = 0
        self.is_open = self.min_subscribers <= 0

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
        if not self.is_open and self.publisher.get_subscription_count() >= self.min_subscribers:
            self.is_open = True
        while self.is_open and self.queue:
            self.publisher.publish(self.queue.popleft())
