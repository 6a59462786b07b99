"""``tracking_monitor``: tracking statistics of measured against desired position.

Aligns ``desired_position`` and ``measured_position`` by ``first_sample`` (never by
arrival time) and publishes a ``tracking`` report (piezo_msgs/TrackingReport) per window
of whole trajectory periods: rms and max error in % of the operating range, hysteresis
width at zero desired position, samples compared and samples missing. Gaps in either
stream are reported on ``/diagnostics`` and counted as missing, never bridged.
"""

from __future__ import annotations

import math

from diagnostic_msgs.msg import DiagnosticStatus
from piezo_waveform import BlockSequencer
from piezo_waveform.ros_glue import DiagnosticsReporter, declare_parameters, run_node, samples_of, waveform_qos
from rclpy.node import Node

from piezo_bringup.tracking import TrackingAligner, crossing_fit_half_width
from piezo_msgs.msg import TrackingReport, Waveform

PARAMETERS = {
    "sample_rate_hz": (63000.0, "Expected sample rate of both streams [Hz]", (1.0e3, 1.0e7)),
    "frequency_hz": (10.0, "Trajectory frequency: windows are whole periods of it [Hz]; 0 = aperiodic",
                     (0.0, 1.0e6)),
    "range_um": (4.0, "Operating range the percentages refer to (4 um for +-2 um) [um]", (1.0e-6, 1.0e4)),
    "offset_um": (0.0, "Desired position at which the hysteresis width is measured [um]", (-1.0e3, 1.0e3)),
    "window_periods": (0, "Periods per report; 0 picks about 0.2 s worth", (0, 100000)),
    "window_samples": (63000, "Window length when frequency_hz is 0 [samples]", (16, 1 << 30)),
    "discard_periods": (2, "Whole periods skipped at the start (transient)", (0, 100000)),
    "phase_origin_sample": (0, "Sample index where the trajectory's period starts", (0, 2**62)),
}


class TrackingMonitor(Node):
    """Publishes ``tracking`` reports per window of whole periods."""

    def __init__(self):
        super().__init__("tracking_monitor")
        self.p = declare_parameters(self, PARAMETERS)
        fs, f = self.p["sample_rate_hz"], self.p["frequency_hz"]
        period = None
        if f > 0:
            period_exact = fs / f
            period = int(round(period_exact))
            if abs(period - period_exact) > 1e-6 * period_exact:
                self.get_logger().warning(f"{fs} S/s / {f} Hz is not a whole number of samples; windows use "
                                          f"{period}-sample periods")
        window_periods = self.p["window_periods"] or (max(1, math.ceil(0.2 * f)) if f > 0 else 1)
        self.aligner = TrackingAligner(period, window_periods=window_periods,
                                       window_samples=None if period else self.p["window_samples"],
                                       range_um=self.p["range_um"], offset_um=self.p["offset_um"],
                                       phase_origin_sample=self.p["phase_origin_sample"],
                                       discard_samples=self.p["discard_periods"] * (period or 0),
                                       fit_half_width=crossing_fit_half_width(period))
        accepted = {"position": {"um"}}
        self.seq = {"desired": BlockSequencer(fs, accepted), "measured": BlockSequencer(fs, accepted)}
        self.blocks = {"desired": 0, "measured": 0}
        self.diag = DiagnosticsReporter(self, "tracking_monitor")
        self.pub = self.create_publisher(TrackingReport, "tracking", 100)
        self.create_subscription(Waveform, "desired_position", lambda m: self._on_block("desired", m), waveform_qos())
        self.create_subscription(Waveform, "measured_position", lambda m: self._on_block("measured", m),
                                 waveform_qos())

    def _on_block(self, stream: str, msg: Waveform) -> None:
        verdict = self.seq[stream].check(msg.first_sample, len(msg.samples), msg.sample_rate, msg.quantity, msg.unit)
        if verdict.kind not in ("ok", "first"):
            self.diag.event(f"{stream}_{verdict.kind}", verdict.detail,
                            DiagnosticStatus.WARN if verdict.accept else DiagnosticStatus.ERROR)
        if not verdict.accept:
            return
        self.blocks[stream] += 1
        samples = samples_of(msg)[verdict.skip:]
        first = msg.first_sample + verdict.skip
        add = self.aligner.add_desired if stream == "desired" else self.aligner.add_measured
        for stats in add(first, samples):
            self._publish(stats)
        self.diag.set_value(f"{stream}_blocks", self.blocks[stream])
        self.diag.publish()

    def _publish(self, s) -> None:
        report = TrackingReport()
        report.header.stamp = self.get_clock().now().to_msg()
        report.first_sample = int(s.first_sample)
        report.samples_compared = int(s.samples_compared)
        report.samples_missing = int(s.samples_missing)
        report.periods = int(s.periods)
        report.sample_rate = float(self.p["sample_rate_hz"])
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
                            f"{s.window_samples} samples missing", DiagnosticStatus.WARN, count=s.samples_missing)


def main(args=None) -> int:
    return run_node(TrackingMonitor, "tracking_monitor", args)


if __name__ == "__main__":
    raise SystemExit(main())
