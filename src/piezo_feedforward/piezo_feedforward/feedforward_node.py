"""``feedforward``: turns ``desired_position`` [um] into ``amplifier_input`` [V] (paper Sec. 2.2).

Modes (parameter ``mode``):

- ``dc_gain``: u = y_d / G(0).
- ``exact_inverse``: eq. 6, u = G^-1 y_d, the stable non-causal inverse (the model's
  non-minimum-phase zeros become an anticausal part, handled by the preview window).
- ``optimal_inverse``: eq. 8, u = G* Q / (R + G* Q G) y_d, with Q = ``error_weight_q``
  and R = ``input_weight_r`` (times (1 + (f / r_corner_hz)^(2 r_order)) above a corner).
- ``iterative``: inversion-based iterative learning for a periodic trajectory
  (:mod:`piezo_feedforward.learning_stream`) on the period the generator announces on ``trajectory``,
  within the limits the hardware side announces on ``drive_limits``; progress on
  ``learning_state`` (piezo_msgs/LearningState). Switching between ``iterative`` and the FIR
  modes at run time is refused (restart the node).

G is the ZOH-discretised model of ``model_file`` (Table 1 or 2), so with truth = model the
inverse is exact on the sampled signal. ``amplifier_input`` sample n carries the same index as
``desired_position`` sample n and leaves once sample n + preview has arrived (latency = preview,
logged and on ``/diagnostics``). Changing ``mode``, Q or R at run time takes effect at the next
block boundary, cross-faded over ``crossfade_samples``. The output is checked against the
``drive_limits`` the amplifier (or a DAQ driver) publishes; a predicted saturation is a warning
on ``/diagnostics`` naming the peak and the limit. The work is
:class:`piezo_feedforward.feedforward.FeedforwardCore`; this node does ROS.
"""

from __future__ import annotations

import math
import time

from piezo_model.limits import AmplifierLimits, DriveLimits
from piezo_model.parameters import FEEDFORWARD, validate_all
from piezo_waveform import WARN
from piezo_waveform.ros_glue import (
    DiagnosticsReporter,
    ParameterHandler,
    latched_qos,
    matched_publisher,
    progress_log_qos,
    run_node,
    samples_of,
    subscribe_waveform,
    waveform_msg,
    waveform_qos,
)
from rclpy.node import Node

from piezo_feedforward.feedforward import FeedforwardCore
from piezo_feedforward.wave_table import save_wave_table
from piezo_msgs.msg import DriveLimits as DriveLimitsMsg
from piezo_msgs.msg import LearningState, TrajectoryInfo, Waveform


def drive_limits_from_msg(msg: DriveLimitsMsg) -> DriveLimits:
    """The hardware side's announcement as :class:`piezo_model.limits.DriveLimits`."""
    return DriveLimits(drive_quantity=msg.drive_quantity, gain=msg.gain,
                       amplifier=AmplifierLimits(msg.output_voltage_limit_v, msg.output_current_limit_a,
                                                 msg.load_capacitance_f),
                       input_range_v=msg.input_range_v if msg.input_range_v > 0 else math.inf)


#: How long the node may stream before missing drive_limits is a warning [s].
LIMITS_GRACE_S = 3.0


class Feedforward(Node):
    """Streams the feedforward input u for the desired trajectory y_d."""

    def __init__(self):
        super().__init__("feedforward")
        self.params = ParameterHandler(self, FEEDFORWARD, self._validate, self._apply)
        reasons = validate_all(FEEDFORWARD, self.params.values)
        if reasons:
            raise ValueError("; ".join(reasons))
        self.diag = DiagnosticsReporter(self, "feedforward")
        self.core = FeedforwardCore(self.params.values, self.diag.event)
        self.pub = matched_publisher(self, self.create_publisher(Waveform, "amplifier_input", waveform_qos()),
                                     "amplifier_input", self.params.values["wait_for_subscribers"], self.diag)
        self.create_timer(0.05, self.pub.flush)
        subscribe_waveform(self, "desired_position", self._on_desired, self.diag)
        self.create_subscription(DriveLimitsMsg, "drive_limits", self._on_limits, latched_qos())
        self.create_subscription(TrajectoryInfo, "trajectory", self._on_trajectory, latched_qos())
        self.learning_pub = None
        if self.core.iterative:
            self.learning_pub = self.create_publisher(LearningState, "learning_state", progress_log_qos())
            subscribe_waveform(self, "measured_position", self._on_measured, self.diag)
        self.blocks_out = 0
        self._peak_shown_v: float | None = None
        self.diag.provide(self._diag_values)
        self._frame_id = ""
        self._first_out_at: float | None = None
        self._table_saved = False
        self._last_state = ""
        self.create_timer(1.0, self._report_waiting)
        self._log_filter("started")

    # ---------------------------------------------------------------- parameters
    def _validate(self, changes: dict) -> str | None:
        reasons = validate_all(FEEDFORWARD, changes)
        if reasons:
            return "; ".join(reasons)
        return self.params.refuse_fixed(changes) or self.core.validate_change(changes)

    def _apply(self, changes: dict) -> None:
        if self.core.apply_change(changes):
            self._log_filter("re-tuned")

    # ---------------------------------------------------------------- inputs from other nodes
    def _on_limits(self, msg: DriveLimitsMsg) -> None:
        try:
            limits = drive_limits_from_msg(msg)
        except ValueError as exc:
            self.diag.event("drive_limits_refused", f"{exc}", WARN)
            return
        self.get_logger().info(f"drive limits: {limits.drive_quantity} drive, gain {limits.gain:g} "
                               f"{limits.drive_unit}/V, {limits.amplifier.output_voltage_limit_v:g} V, "
                               f"{limits.amplifier.output_current_limit_a:g} A into "
                               f"{limits.amplifier.load_capacitance_f:.3g} F")
        self._handle_events(self.core.set_drive_limits(limits))
        self._send(*self.core.release_held())

    def _on_trajectory(self, msg: TrajectoryInfo) -> None:
        self._handle_events(self.core.set_trajectory(msg.period_samples, msg.first_sample))
        if self.core.iterative:
            self.get_logger().info(f"trajectory: {msg.kind}, period {msg.period_samples} samples")
        self._send(*self.core.release_held())

    def _report_waiting(self) -> None:
        missing = self.core.waiting_for
        if missing:
            self.diag.condition(WARN, "iterative mode waiting for " + " and ".join(missing))
        elif self.core.drive_limits is None and self._first_out_at is not None \
                and time.monotonic() - self._first_out_at > LIMITS_GRACE_S:
            # Only once it streams (and discovery has had a moment): at start-up the hardware side
            # publishes its limits when it is configured, which may come after this node is up.
            self.diag.condition(WARN, "no drive_limits received: saturation is not predicted (the amplifier or "
                                "the DAQ driver publishes them)")
        else:
            self.diag.condition(message="")
        self.diag.publish()

    # ---------------------------------------------------------------- streams
    def _on_desired(self, msg: Waveform) -> None:
        self._frame_id = msg.header.frame_id
        self._send(*self.core.push_desired(msg.first_sample, samples_of(msg), msg.sample_rate, msg.quantity,
                                           msg.unit))

    def _send(self, outs, events) -> None:
        self._handle_events(events)
        for first, u in outs:
            self.pub.publish(waveform_msg(first, u, self.core.fs, "voltage", "V",
                                          stamp=self.get_clock().now().to_msg(), frame_id=self._frame_id))
            self.blocks_out += 1
            if self._first_out_at is None:
                self._first_out_at = time.monotonic()
        if outs:
            # As of these blocks (a status that an event sent while they were computed showed the
            # peak before them); formatted only when a status goes out.
            if self.core.predicted_peak_input_v is not None:
                self._peak_shown_v = self.core.predicted_peak_input_v
            self.diag.publish()

    def _diag_values(self) -> dict:
        """The per-block figures, read when a status goes out (none before the first block left)."""
        values = {"blocks_out": self.blocks_out} if self.blocks_out else {}
        if self._peak_shown_v is not None:
            values["predicted_peak_input_v"] = f"{self._peak_shown_v:.4g}"
        return values

    def _on_measured(self, msg: Waveform) -> None:
        self._handle_events(self.core.push_measured(msg.first_sample, samples_of(msg), msg.sample_rate,
                                                    msg.quantity, msg.unit))

    # ---------------------------------------------------------------- learning
    def _handle_events(self, events) -> None:
        for ev in events:
            kind = ev["kind"]
            if kind == "iteration":
                self.get_logger().info(
                    f"iteration {ev['iteration']}: rms {ev['raw_rms_percent']:.3f} % raw, "
                    f"{ev['repeatable_rms_percent']:.3f} % repeatable ({ev['periods']} periods), learned band "
                    f"{ev['band_rms_percent']:.3f} %; {ev['action']}"
                    + (f", next table from sample {ev['table_start_sample']}" if "table_start_sample" in ev else ""))
                self._publish_state(ev)
            elif kind == "learning_stopped":
                self.get_logger().info(f"learning stopped ({ev['reason']}) after {ev['iterations']} updates; keeping "
                                       f"the table of iteration {ev.get('best_iteration')}")
                self._publish_state(ev)
                self._save_table()
            elif kind == "learning_started":
                self.get_logger().info(
                    f"iterative: period {ev['period_samples']} samples, {ev['learned_harmonics']} harmonics learned "
                    f"from the model, not learned (model uncertain): {ev['excluded_harmonics_hz'][:12]} Hz, from the "
                    f"measured response: {ev['measured_harmonics_hz'][:12]} Hz; worst contraction "
                    f"{ev['max_contraction']}; initial table within limits: {ev['initial_within_limits']}")
                self._publish_state(ev)
            else:  # period_gap, trajectory_changed, collection_restarted
                self.diag.event(kind, ev.get("detail", str(ev)), WARN)
                self._publish_state(ev)

    def _publish_state(self, ev: dict) -> None:
        ls = self.core.learning
        if self.learning_pub is None:
            return
        learner = ls.learner if ls is not None else None
        msg = LearningState(state=ls.state if ls is not None else "waiting")
        msg.header.stamp = self.get_clock().now().to_msg()
        if learner is not None:
            msg.iteration = int(learner.iteration)
            msg.learned_harmonics = int(learner.learned.sum())
            best = learner.best_iteration
            msg.best_iteration = -1 if best is None else best
            msg.stop_reason = learner.stop_reason
            msg.period_samples = int(ls.period_samples)
            if ls.version is not None and ls.version.start >= 0:
                msg.table_start_sample = int(ls.version.start)
        if ev.get("kind") == "iteration":
            msg.raw_rms_error_percent = float(ev["raw_rms_percent"])
            msg.repeatable_rms_error_percent = float(ev["repeatable_rms_percent"])
            msg.band_rms_error_percent = float(ev["band_rms_percent"])
            msg.periods = int(ev["periods"])
            msg.action = str(ev["action"])
        else:
            msg.best_iteration = -1 if learner is None else msg.best_iteration
        self.learning_pub.publish(msg)
        self.diag.set_value("ilc_state", msg.state)
        self.diag.set_value("ilc_iteration", msg.iteration)

    def _save_table(self) -> None:
        path = self.params.values["wave_table_file"]
        table = self.core.learning.table if self.core.learning is not None else None
        if not path or table is None:
            return
        try:
            save_wave_table(path, table)
            self._table_saved = True
            self.get_logger().info(f"wave table saved to {path}")
        except (OSError, ValueError) as exc:
            self.diag.event("wave_table_save_failed", str(exc), WARN)

    def prepare_stop(self) -> None:
        ls = self.core.learning
        if ls is not None and ls.learner is not None and not self._table_saved and ls.learner.iteration > 0:
            self._save_table()

    def _log_filter(self, what: str) -> None:
        model = self.core.model
        if self.core.iterative:
            self.get_logger().info(f"{what}: iterative on {self.params.values['model_file']} (G(0) = "
                                   f"{model.dc_gain():.6g} {model.output_unit}/{model.input_unit}), no preview latency")
            self.diag.set_value("preview_samples", 0)
            return
        f = self.core.fir
        self.get_logger().info(
            f"{what}: {self.params.values['mode']} on {self.params.values['model_file']} (G(0) = {model.dc_gain():.6g} "
            f"{model.output_unit}/{model.input_unit}), preview {f.preview_samples} samples "
            f"({1e3 * f.latency_s:.1f} ms latency), tail {f.tail_samples} samples")
        self.diag.set_value("preview_samples", f.preview_samples)
        self.diag.set_value("latency_ms", f"{1e3 * f.latency_s:.3f}")


def main(args=None) -> int:
    return run_node(Feedforward, "feedforward", args)


if __name__ == "__main__":
    raise SystemExit(main())
