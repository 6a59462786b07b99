"""``tracking_monitor``: tracking statistics of measured against desired position.

Aligns ``desired_position`` and ``measured_position`` by ``first_sample`` (never by arrival time)
and publishes a ``tracking`` report (piezo_msgs/TrackingReport) per window of whole trajectory
periods: rms and max error in % of the operating range, hysteresis width at zero desired position,
samples compared and samples missing. The period comes from the generator's latched ``trajectory``
topic, so a frequency set on the generator (at start or with ``ros2 param set``) is followed here.
Gaps are reported on ``/diagnostics`` and counted as missing, never bridged; a stream that restarts
or jumps is followed (:class:`piezo_bringup.monitor.MonitorCore` does the work).
"""

from __future__ import annotations

from piezo_model.parameters import MONITOR, validate_all
from piezo_waveform import WARN
from piezo_waveform.ros_glue import (
    DiagnosticsReporter,
    ParameterHandler,
    latched_qos,
    run_node,
    samples_of,
    subscribe_waveform,
)
from rclpy.node import Node

from piezo_bringup.monitor import MonitorCore
from piezo_msgs.msg import TrackingReport, TrajectoryInfo, Waveform


class TrackingMonitor(Node):
    """Publishes ``tracking`` reports per window of whole periods."""

    def __init__(self):
        super().__init__("tracking_monitor")
        self.params = ParameterHandler(self, MONITOR, lambda changes: "; ".join(validate_all(MONITOR, changes)) or None,
                                       self._apply)
        self.diag = DiagnosticsReporter(self, "tracking_monitor")
        self.core = MonitorCore(self.params.values, self.diag.event)
        self.pub = self.create_publisher(TrackingReport, "tracking", 100)
        subscribe_waveform(self, "desired_position", lambda m: self._on_block("desired", m), self.diag)
        subscribe_waveform(self, "measured_position", lambda m: self._on_block("measured", m), self.diag)
        self.create_subscription(TrajectoryInfo, "trajectory", self._on_trajectory, latched_qos())

    def _apply(self, changes: dict) -> None:
        for stats in self.core.reconfigure(changes):
            self._publish(stats)
        self.get_logger().info(f"applied {changes} from the next period boundary")

    def _on_trajectory(self, msg: TrajectoryInfo) -> None:
        for stats in self.core.set_trajectory(msg.period_samples, msg.first_sample, msg.transition_samples,
                                              msg.sample_rate, msg.frequency_hz):
            self._publish(stats)
        self.get_logger().info(f"trajectory {msg.kind}: period {msg.period_samples} samples "
                               f"({self.core.cycles_per_period} cycles of {msg.frequency_hz:g} Hz) from sample "
                               f"{msg.first_sample}")

    def _on_block(self, stream: str, msg: Waveform) -> None:
        for stats in self.core.add(stream, msg.first_sample, samples_of(msg), msg.sample_rate, msg.quantity,
                                   msg.unit):
            self._publish(stats)
        self.diag.set_value(f"{stream}_blocks", self.core.blocks[stream])
        self.diag.publish()

    def _publish(self, s) -> None:
        report = TrackingReport()
        report.header.stamp = self.get_clock().now().to_msg()
        report.first_sample = int(s.first_sample)
        report.samples_compared = int(s.samples_compared)
        report.samples_missing = int(s.samples_missing)
        report.periods = int(s.periods)
        report.sample_rate = float(self.core.sample_rate or 0.0)
        report.range_um = float(s.range_um)
        report.rms_error_percent = float(s.rms_error_percent)
        report.max_error_percent = float(s.max_error_percent)
        report.rms_error_um = float(s.rms_error_um)
        report.max_error_um = float(s.max_error_um)
        report.hysteresis_width_percent = float(s.hysteresis_width_percent)
        report.hysteresis_width_um = float(s.hysteresis_width_um)
        self.pub.publish(report)
        if s.samples_missing:
            self.diag.event("samples_missing", f"window at {s.first_sample}: {s.samples_missing} of "
                            f"{s.window_samples} samples missing", WARN, count=s.samples_missing)


def main(args=None) -> int:
    return run_node(TrackingMonitor, "tracking_monitor", args)


if __name__ == "__main__":
    raise SystemExit(main())
