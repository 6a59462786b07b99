"""A node's health on ``/diagnostics``: counted events and a persistent condition, in bounded bursts."""

from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from piezo_waveform.intake import ERROR, OK, WARN

__all__ = ["DiagnosticsReporter"]

_LEVELS = {OK: DiagnosticStatus.OK, WARN: DiagnosticStatus.WARN, ERROR: DiagnosticStatus.ERROR}


class DiagnosticsReporter:
    """Publishes this node's health on ``/diagnostics`` (diagnostic_msgs/DiagnosticArray).

    Events (a gap, a saturation, a refused block) are counted per kind (values ``<kind>``, and
    ``last_<kind>`` with the latest detail) and logged (throttled to one line per second per
    severity). A status is published every ``period_s`` (its own timer),
    and at once when an event comes; if the last status left less than ``burst_interval_s`` ago,
    the event's status goes out when that interval has passed. A burst of bad blocks therefore
    gives at most 1 / burst_interval_s statuses per second, each carrying every count, and no event
    is left unpublished. The published level is the worst of the events since the last status and
    the node's persistent condition (:meth:`condition`, e.g. "waiting for drive limits"), which
    stays until changed.

    Figures that change with every block (counts, the DAQ's lead) are not formatted per block:
    :meth:`provide` registers a callable whose values are read when a status goes out.
    """

    def __init__(self, node, name: str, period_s: float = 1.0, hardware_id: str = "",
                 burst_interval_s: float = 0.1):
        self.node = node
        self.name = name
        self.hardware_id = hardware_id
        self.period_s = float(period_s)
        self.burst_interval_s = float(burst_interval_s)
        self.pub = node.create_publisher(DiagnosticArray, "/diagnostics", 100)
        self.counts: dict[str, int] = {}
        self.values: dict[str, str] = {}
        self.level = DiagnosticStatus.OK
        self.message = "ok"
        self._condition = (DiagnosticStatus.OK, "")
        self._last = 0.0
        self._pending = False
        self._providers: list = []
        self.timer = node.create_timer(self.burst_interval_s, self._tick)

    @staticmethod
    def _level(level) -> bytes:
        return _LEVELS.get(level, level) if isinstance(level, int) else level

    def event(self, kind: str, message: str, level=WARN, count: int = 1) -> None:
        """Count an event of ``kind``, log it, and publish soon (see class notes)."""
        level = self._level(level)
        self.counts[kind] = self.counts.get(kind, 0) + int(count)
        # Several events may share one status (bursts): the message is the worst of them (the
        # latest among equals), and each kind's latest detail stays in the values (``last_<kind>``).
        self.values[f"last_{kind}"] = message
        if level >= self.level:
            self.message = f"{kind}: {message}"
        self.level = max(self.level, level)
        log = self.node.get_logger()
        # Two call sites: rclpy keys throttling state by call site and refuses a severity
        # change at one.
        if level >= DiagnosticStatus.ERROR:
            log.error(f"{kind}: {message}", throttle_duration_sec=1.0)
        else:
            log.warning(f"{kind}: {message}", throttle_duration_sec=1.0)
        self.publish(force=True)

    def condition(self, level=OK, message: str = "") -> None:
        """Set the persistent part of the status (OK and '' clears it)."""
        new = (self._level(level), message)
        if new != self._condition:
            self._condition = new
            if message:
                log = self.node.get_logger()
                (log.error if new[0] >= DiagnosticStatus.ERROR else
                 log.warning if new[0] >= DiagnosticStatus.WARN else log.info)(message)
            self.publish(force=True)

    def set_value(self, key: str, value) -> None:
        self.values[key] = str(value)

    def provide(self, values) -> None:
        """Read ``values()`` (a ``{key: value}`` dict) into the values whenever a status is published.

        For what would otherwise be :meth:`set_value` on every block: the key holds ``str(value)``
        of the latest publish, and a key the dict leaves out keeps its last value (or stays absent).
        """
        self._providers.append(values)

    def _tick(self) -> None:
        self.publish(force=self._pending)

    def publish(self, force: bool = False) -> None:
        now = time.monotonic()
        wait = self.burst_interval_s if force else self.period_s
        if now - self._last < wait:
            self._pending = self._pending or force
            return
        self._last = now
        self._pending = False
        for provider in self._providers:
            for key, value in provider().items():
                self.values[key] = str(value)
        level = max(self.level, self._condition[0])
        message = self.message if self.level >= self._condition[0] or not self._condition[1] else self._condition[1]
        status = DiagnosticStatus(level=level, name=f"{self.node.get_fully_qualified_name()}: {self.name}",
                                  message=message, hardware_id=self.hardware_id)
        status.values = [KeyValue(key=k, value=str(v)) for k, v in sorted(self.counts.items())]
        status.values += [KeyValue(key=k, value=v) for k, v in sorted(self.values.items())]
        arr = DiagnosticArray()
        arr.header.stamp = self.node.get_clock().now().to_msg()
        arr.status = [status]
        self.pub.publish(arr)
        # After reporting, events fall back to OK until the next one; the condition stays.
        self.level = DiagnosticStatus.OK
        self.message = self._condition[1] or "ok"
