"""``feedforward``: turns ``desired_position`` [um] into ``amplifier_input`` [V] (paper Sec. 2.2).

Modes (parameter ``mode``):

- ``dc_gain``: u = y_d / G(0).
- ``exact_inverse``: eq. 6, u = G^-1 y_d, the stable non-causal inverse (the model's
  non-minimum-phase zeros become an anticausal part, handled by the preview window).
- ``optimal_inverse``: eq. 8, u = G* Q / (R + G* Q G) y_d, with Q = ``error_weight_q``
  and R = ``input_weight_r`` (times (1 + (f / r_corner_hz)^(2 r_order)) above a corner).

G is the ZOH-discretised model of ``model_file`` (Table 1 or 2), so with truth = model
the inverse is exact on the sampled signal. The filter runs as a two-sided FIR by
overlap-save: ``amplifier_input`` sample n carries the same index as ``desired_position``
sample n and leaves once sample n + preview has arrived (latency = preview, logged at
start). Changing ``mode``, Q or R at run time takes effect at the next block boundary,
cross-faded over ``crossfade_samples``. Every few blocks the recent output is checked
against the amplifier limits and a warning names the frequency that would saturate.
"""

from __future__ import annotations

import sys

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
from piezo_waveform import BlockSequencer
from piezo_waveform.ros_glue import (
    DiagnosticsReporter,
    MatchedPublisher,
    declare_parameters,
    samples_of,
    waveform_msg,
    waveform_qos,
)
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node

from piezo_feedforward.inverse import predict_limits
from piezo_feedforward.stream import FeedforwardStream, design
from piezo_msgs.msg import Waveform

PARAMETERS = {
    "mode": ("optimal_inverse", "dc_gain | exact_inverse (eq. 6) | optimal_inverse (eq. 8)"),
    "model_file": ("table1_voltage", "Model of G: a shipped name (table1_voltage, table2_charge) or a YAML path"),
    "sample_rate_hz": (63000.0, "Sample rate of desired_position [Hz]", (1.0e3, 1.0e7)),
    "block_size": (1024, "Samples per internal FFT segment (match the generator's block size)", (16, 1 << 20)),
    "error_weight_q": (1.0, "Q of eq. 7: weight on the tracking error", (0.0, 1.0e12)),
    "input_weight_r": (0.0, "R of eq. 7: weight on the input [(um/V)^2 relative to Q]", (0.0, 1.0e12)),
    "r_corner_hz": (0.0, "R grows as (1 + (f/r_corner)^(2 r_order)) above this [Hz]; 0 = flat", (0.0, 1.0e7)),
    "r_order": (2, "Order of R's growth above r_corner_hz", (1, 8)),
    "preview_samples": (-1, "Anticausal FIR length (look-ahead); -1 = automatic", (-1, 1 << 22)),
    "tail_samples": (-1, "Causal FIR length; -1 = automatic", (-1, 1 << 22)),
    "crossfade_samples": (630, "Cross-fade length when mode, Q or R change at run time [samples]", (1, 1 << 22)),
    "output_voltage_limit": (300.0, "Amplifier voltage limit, for the saturation prediction [V]", (1.0, 5000.0)),
    "output_current_limit": (0.1, "Amplifier current limit, for the saturation prediction [A]", (1.0e-6, 100.0)),
    "load_capacitance_f": (15e-9, "Piezo capacitance C_L, for the saturation prediction [F]", (1.0e-12, 1.0e-3)),
    "limit_check_samples": (65536, "Output history checked against the amplifier limits [samples]",
                            (1024, 1 << 24)),
    "max_block_samples": (1 << 20, "Larger input blocks are refused", (1, 1 << 26)),
    "wait_for_subscribers": (1, "Hold the first blocks until amplifier_input has this many subscriptions",
                             (0, 100)),
}
FILTER_PARAMS = ("mode", "model_file", "error_weight_q", "input_weight_r", "r_corner_hz", "r_order",
                 "preview_samples", "tail_samples")


class Feedforward(Node):
    """Streams the feedforward input u for the desired trajectory y_d."""

    def __init__(self):
        super().__init__("feedforward")
        self.p = declare_parameters(self, PARAMETERS)
        fir, self.model = design(self.p)
        self.stream = None
        self.fir = fir
        self.seq = BlockSequencer(self.p["sample_rate_hz"], {"position": {"um"}},
                                  max_block_samples=self.p["max_block_samples"])
        self.diag = DiagnosticsReporter(self, "feedforward")
        self.pub = MatchedPublisher(self.create_publisher(Waveform, "amplifier_input", waveform_qos()),
                                    self.p["wait_for_subscribers"])
        self.create_timer(0.05, self.pub.flush)
        self.create_subscription(Waveform, "desired_position", self._on_desired, waveform_qos())
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.recent = np.zeros(0)
        self.blocks_out = 0
        self._nonfinite_reported = 0
        self._log_filter("started")

    def _log_filter(self, what: str) -> None:
        f = self.fir
        self.get_logger().info(
            f"{what}: {self.p['mode']} on {self.p['model_file']} (G(0) = {self.model.dc_gain():.6g} "
            f"{self.model.output_unit}/{self.model.input_unit}), preview {f.preview_samples} samples "
            f"({1e3 * f.latency_s:.1f} ms latency), tail {f.tail_samples} samples")
        self.diag.set_value("preview_samples", f.preview_samples)
        self.diag.set_value("latency_ms", f"{1e3 * f.latency_s:.3f}")

    # ---------------------------------------------------------------- parameters
    def _on_set_parameters(self, params) -> SetParametersResult:
        changed = {p.name: p.value for p in params}
        fixed = {"sample_rate_hz", "block_size"} & set(changed)
        if fixed:
            return SetParametersResult(successful=False, reason=f"{sorted(fixed)} cannot change while streaming")
        if set(changed) & set(FILTER_PARAMS):
            trial = dict(self.p)
            trial.update(changed)
            try:
                fir, model = design(trial)
            except (ValueError, OSError) as exc:
                return SetParametersResult(successful=False, reason=str(exc))
            self.p.update(changed)
            self.fir, self.model = fir, model
            if self.stream is not None:
                self.stream.switch(fir)  # next block boundary, cross-faded
            self._log_filter("re-tuned")
            return SetParametersResult(successful=True)
        self.p.update(changed)
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ stream
    def _on_desired(self, msg: Waveform) -> None:
        verdict = self.seq.check(msg.first_sample, len(msg.samples), msg.sample_rate, msg.quantity, msg.unit)
        if verdict.kind not in ("ok", "first"):
            self.diag.event(verdict.kind, verdict.detail,
                            DiagnosticStatus.WARN if verdict.accept else DiagnosticStatus.ERROR)
        if not verdict.accept:
            return
        first = msg.first_sample + verdict.skip
        if self.stream is None or verdict.kind in ("gap", "restart", "first"):
            # A new segment: outputs still waiting for preview beyond the gap are dropped.
            self.stream = FeedforwardStream(self.fir, self.p["block_size"], first, self.p["crossfade_samples"])
        out_first, u = self.stream.push(samples_of(msg)[verdict.skip:])
        if self.stream.nonfinite_replaced > self._nonfinite_reported:
            n = self.stream.nonfinite_replaced - self._nonfinite_reported
            self._nonfinite_reported = self.stream.nonfinite_replaced
            self.diag.event("nonfinite_desired", f"{n} non-finite samples in block {msg.first_sample} held at the "
                            "last finite value", DiagnosticStatus.ERROR, count=n)
        if len(u) == 0:
            return
        self.pub.publish(waveform_msg(out_first, u, self.p["sample_rate_hz"], "voltage", "V",
                                      stamp=self.get_clock().now().to_msg(), frame_id=msg.header.frame_id))
        self.blocks_out += 1
        self._check_limits(u)
        self.diag.set_value("blocks_out", self.blocks_out)
        self.diag.publish()

    def _check_limits(self, u: np.ndarray) -> None:
        self.recent = np.concatenate([self.recent, u])[-self.p["limit_check_samples"]:]
        if self.blocks_out % 16 or len(self.recent) < 1024:
            return
        pred = predict_limits(self.recent, self.p["sample_rate_hz"], self.model.amplifier_gain,
                              voltage_limit_v=self.p["output_voltage_limit"],
                              current_limit_a=self.p["output_current_limit"],
                              load_capacitance_f=self.p["load_capacitance_f"], drive=self.model.drive)
        self.diag.set_value("predicted_peak_input_v", f"{pred['peak_input_v']:.4g}")
        if pred.get("warning"):
            self.diag.event("saturation_predicted", pred["warning"], DiagnosticStatus.WARN)


def main(args=None) -> int:
    rclpy.init(args=args)
    try:
        node = Feedforward()
    except (ValueError, OSError, rclpy.exceptions.ParameterException) as exc:
        # Refused parameters: say why and exit non-zero (run-time errors are not caught here).
        print(f"feedforward: invalid parameters: {exc}", file=sys.stderr, flush=True)
        rclpy.try_shutdown()
        return 2
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
