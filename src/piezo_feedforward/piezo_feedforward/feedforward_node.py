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

- ``iterative``: inversion-based iterative learning for a periodic trajectory
  (:mod:`piezo_feedforward.learning`). The period is ``period_samples`` or fs /
  ``trajectory_frequency_hz``. The node keeps a one-period wave table u (initialised from the
  optimal inverse of the first received period of y_d, or loaded from ``wave_table_file``),
  answers every desired_position sample n with u[n mod P] (aligned to the trajectory's phase by
  the sample index), subscribes ``measured_position``, collects complete periods (aligned by
  ``first_sample``; a period with a gap is skipped and reported on ``/diagnostics``), and after
  ``ilc_periods_per_iteration`` periods updates u = u + L (y_d - y) on the harmonics that satisfy
  the convergence condition (``ilc_*`` parameters). The new table starts at the next period
  boundary not yet sent (the graph's latency delays it; the learning bookkeeping is by sample
  index), cross-faded over ``crossfade_samples``. Learning stops when the error stops
  improving; the best table is kept and saved to ``wave_table_file`` (.npy) if set. Switching
  between ``iterative`` and the FIR modes at run time is refused (restart the node).
"""

from __future__ import annotations

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from piezo_waveform import BlockSequencer
from piezo_waveform.ros_glue import (
    DiagnosticsReporter,
    MatchedPublisher,
    declare_parameters,
    run_node,
    samples_of,
    waveform_msg,
    waveform_qos,
)
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node

from piezo_feedforward.inverse import stream_peaks
from piezo_feedforward.stream import FeedforwardStream, design
from piezo_msgs.msg import Waveform

# Modes this node runs itself (stream.design() handles the FIR modes).
ITERATIVE_MODES = {"iterative"}

PARAMETERS = {
    "mode": ("optimal_inverse", "dc_gain | exact_inverse (eq. 6) | optimal_inverse (eq. 8) | iterative (ILC)"),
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
    "limit_check_samples": (65536, "Output checked against the amplifier limits in stretches of this many samples",
                            (1024, 1 << 24)),
    "max_block_samples": (1 << 20, "Larger input blocks are refused", (1, 1 << 26)),
    "wait_for_subscribers": (1, "Hold the first blocks until amplifier_input has this many subscriptions",
                             (0, 100)),
    # ---- iterative mode (piezo_feedforward.learning)
    "period_samples": (0, "iterative: trajectory period [samples]; 0 derives it from trajectory_frequency_hz",
                       (0, 1 << 24)),
    "trajectory_frequency_hz": (0.0, "iterative: fundamental of the periodic trajectory [Hz]; fs / f must be an "
                                "integer", (0.0, 1.0e6)),
    "wave_table_file": ("", "iterative: .npy wave table (one period of u [V], sample 0 = index 0 mod P): loaded at "
                        "start if it exists, and the learned table is saved to it when learning stops"),
    "ilc_learning_enabled": (True, "iterative: learn (true) or only replay the table (false); may change at run time"),
    "ilc_learning_gain": (0.7, "iterative: learning gain rho; convergence needs |1 - a| + a d < 1 per harmonic",
                          (0.01, 1.99)),
    "ilc_max_frequency_hz": (2500.0, "iterative: Q-filter cutoff, no harmonic above is learned [Hz]", (0.0, 1.0e6)),
    "ilc_resonance_uncertainty": (0.03, "iterative: stated relative uncertainty of the model's resonance and zero "
                                  "frequencies", (0.0, 0.5)),
    "ilc_damping_uncertainty": (1.6, "iterative: stated uncertainty factor (>= 1) of their damping ratios",
                                (1.0, 100.0)),
    "ilc_gain_uncertainty": (0.1, "iterative: stated relative uncertainty of the DC gain", (0.0, 10.0)),
    "ilc_max_uncertainty": (0.8, "iterative: harmonics whose model error bound d reaches this are not learned "
                            "from the model (< 1)", (0.0, 0.99)),
    "ilc_measured_response": (True, "iterative: learn the trajectory's own harmonics the model cannot from the "
                              "measured response Y/U"),
    "ilc_input_weight_r": (0.0, "iterative: R of the learning operator rho G*/(|G|^2 + R) [(um/V)^2]",
                           (0.0, 1.0e12)),
    "ilc_r_corner_hz": (0.0, "iterative: that R grows as (1 + (f/corner)^(2 r_order)) above this [Hz]; 0 = flat",
                        (0.0, 1.0e7)),
    "ilc_periods_per_iteration": (0, "iterative: measured periods averaged per update; 0 = max(2, ceil(0.03 s x f))",
                                  (0, 1 << 20)),
    "ilc_settle_s": (0.05, "iterative: measured signal discarded after a new table takes effect [s]", (0.0, 60.0)),
    "ilc_max_iterations": (30, "iterative: updates before learning stops", (0, 100000)),
    "ilc_patience": (3, "iterative: stop after this many updates without improvement", (1, 1000)),
    "ilc_min_improvement": (0.03, "iterative: relative error decrease that counts as an improvement", (0.0, 1.0)),
    "daq_limit_v": (0.0, "iterative: DAQ output range: the learned |u| stays within ilc_limit_margin of it [V]; "
                    "0 = none of its own (the amplifier limits below apply; 10 for a +-10 V DAQ)", (0.0, 1000.0)),
    "ilc_limit_margin": (0.9, "iterative: fraction of the DAQ and amplifier limits the learned input may use",
                         (0.05, 1.0)),
    "range_um": (4.0, "iterative: operating range for the error statistics [um]", (1.0e-6, 1.0e6)),
}
ILC_RUNTIME = ("ilc_learning_enabled", "wave_table_file")
FILTER_PARAMS = ("mode", "model_file", "error_weight_q", "input_weight_r", "r_corner_hz", "r_order",
                 "preview_samples", "tail_samples")


class Feedforward(Node):
    """Streams the feedforward input u for the desired trajectory y_d."""

    def __init__(self):
        super().__init__("feedforward")
        self.p = declare_parameters(self, PARAMETERS)
        self.learning = None
        if self.p["mode"] in ITERATIVE_MODES:
            fir, self.model = None, None
            self.learning = self._make_learning(self.p)
            self.model = self.learning.model
        else:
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
        if self.learning is not None:
            self.mseq = BlockSequencer(self.p["sample_rate_hz"], {"position": {"um"}},
                                       max_block_samples=self.p["max_block_samples"])
            self.create_subscription(Waveform, "measured_position", self._on_measured, waveform_qos())
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.recent: list[np.ndarray] = []
        self._recent_n = 0
        self._last_u = np.zeros(0)
        self.blocks_out = 0
        self._nonfinite_reported = 0
        self._table_saved = False
        self._log_filter("started")

    # ------------------------------------------------------------ iterative
    @staticmethod
    def _make_learning(p: dict):
        """The LearningStream the parameters describe (raises ValueError with a reason)."""
        from pathlib import Path

        from piezo_feedforward.learning import InputLimits, LearningConfig, LearningStream, load_wave_table
        from piezo_feedforward.lti_model import load_model

        fs = p["sample_rate_hz"]
        period = int(p["period_samples"])
        if period == 0:
            f = p["trajectory_frequency_hz"]
            if not f > 0:
                raise ValueError("mode 'iterative' needs period_samples or trajectory_frequency_hz")
            ratio = fs / f
            period = int(round(ratio))
            if abs(ratio - period) > 1e-9 * ratio:
                raise ValueError(f"mode 'iterative': fs / trajectory_frequency_hz = {ratio} is not an integer period")
        if period < 4:
            raise ValueError(f"mode 'iterative': period of {period} samples is too short")
        model = load_model(p["model_file"])
        cfg = LearningConfig(learning_gain=p["ilc_learning_gain"], max_frequency_hz=p["ilc_max_frequency_hz"],
                             resonance_uncertainty=p["ilc_resonance_uncertainty"],
                             damping_uncertainty=p["ilc_damping_uncertainty"],
                             gain_uncertainty=p["ilc_gain_uncertainty"], max_uncertainty=p["ilc_max_uncertainty"],
                             measured_response=bool(p["ilc_measured_response"]),
                             input_weight_r=p["ilc_input_weight_r"], r_corner_hz=p["ilc_r_corner_hz"],
                             r_order=p["r_order"], min_improvement=p["ilc_min_improvement"],
                             patience=p["ilc_patience"], max_iterations=p["ilc_max_iterations"],
                             range_um=p["range_um"])
        limits = InputLimits.for_model(model, daq_limit_v=p["daq_limit_v"] or float("inf"),
                                       voltage_limit_v=p["output_voltage_limit"],
                                       current_limit_a=p["output_current_limit"],
                                       load_capacitance_f=p["load_capacitance_f"], margin=p["ilc_limit_margin"])
        initial = None
        if p["wave_table_file"] and Path(p["wave_table_file"]).expanduser().is_file():
            initial = load_wave_table(p["wave_table_file"], period)
        ppi = int(p["ilc_periods_per_iteration"]) or max(2, int(np.ceil(0.03 * fs / period)))
        inverse = dict(mode="optimal_inverse", error_weight_q=p["error_weight_q"],
                       input_weight_r=p["input_weight_r"], r_corner_hz=p["r_corner_hz"], r_order=p["r_order"])
        return LearningStream(model, fs, period, cfg, limits, inverse,
                              settle_samples=int(round(p["ilc_settle_s"] * fs)), periods_per_iteration=ppi,
                              crossfade_samples=min(int(p["crossfade_samples"]), period),
                              initial_u=initial, learning_enabled=bool(p["ilc_learning_enabled"]))

    def _on_measured(self, msg: Waveform) -> None:
        verdict = self.mseq.check(msg.first_sample, len(msg.samples), msg.sample_rate, msg.quantity, msg.unit)
        if verdict.kind not in ("ok", "first"):
            self.diag.event(f"measured_{verdict.kind}", verdict.detail,
                            DiagnosticStatus.WARN if verdict.accept else DiagnosticStatus.ERROR)
        if not verdict.accept:
            return
        self._handle_events(self.learning.push_measured(msg.first_sample + verdict.skip,
                                                        samples_of(msg)[verdict.skip:]))

    def _handle_events(self, events) -> None:
        for ev in events:
            kind = ev["kind"]
            if kind == "iteration":
                for key in ("iteration", "raw_rms_percent", "repeatable_rms_percent", "band_rms_percent", "action",
                            "table_start_sample"):
                    if ev.get(key) is not None:
                        v = ev[key]
                        self.diag.set_value(f"ilc_{key}", f"{v:.5g}" if isinstance(v, float) else v)
                self.diag.set_value("ilc_state", "learning")
                self.get_logger().info(
                    f"iteration {ev['iteration']}: rms {ev['raw_rms_percent']:.3f} % raw, "
                    f"{ev['repeatable_rms_percent']:.3f} % repeatable ({ev['periods']} periods), learned band "
                    f"{ev['band_rms_percent']:.3f} %; {ev['action']}"
                    + (f", next table from sample {ev['table_start_sample']}" if "table_start_sample" in ev else ""))
                self.diag.publish(force=True)
            elif kind == "learning_stopped":
                self.diag.set_value("ilc_state", "stopped")
                self.diag.set_value("ilc_stop_reason", ev["reason"])
                self.diag.set_value("ilc_best_iteration", ev.get("best_iteration"))
                self.get_logger().info(f"learning stopped ({ev['reason']}) after {ev['iterations']} updates; keeping "
                                       f"the table of iteration {ev.get('best_iteration')}")
                self._save_table()
                self.diag.publish(force=True)
            elif kind == "learning_started":
                self.diag.set_value("ilc_state", "learning" if self.learning.learning_enabled else "replay")
                self.diag.set_value("ilc_period_samples", ev["period_samples"])
                self.diag.set_value("ilc_learned_harmonics", ev["learned_harmonics"])
                self.get_logger().info(
                    f"iterative: period {ev['period_samples']} samples, {ev['learned_harmonics']} harmonics learned "
                    f"from the model, not learned (model uncertain): {ev['excluded_harmonics_hz'][:12]} Hz, from the "
                    f"measured response: {ev['measured_harmonics_hz'][:12]} Hz; worst contraction "
                    f"{ev['max_contraction']}; initial table within limits: {ev['initial_within_limits']}")
                self.diag.publish(force=True)
            else:  # period_gap, trajectory_changed, collection_restarted
                self.diag.event(kind, ev.get("detail", str(ev)), DiagnosticStatus.WARN)

    def _save_table(self) -> None:
        path = self.p["wave_table_file"]
        if not path or self.learning is None or self.learning.table is None:
            return
        from piezo_feedforward.learning import save_wave_table

        try:
            save_wave_table(path, self.learning.table)
            self._table_saved = True
            self.get_logger().info(f"wave table saved to {path}")
        except (OSError, ValueError) as exc:
            self.diag.event("wave_table_save_failed", str(exc), DiagnosticStatus.ERROR)

    def destroy_node(self):
        if self.learning is not None and self.learning.learner is not None and not self._table_saved \
                and self.learning.learner.iteration > 0:
            self._save_table()
        return super().destroy_node()

    def _log_filter(self, what: str) -> None:
        if self.learning is not None:
            self.get_logger().info(f"{what}: iterative on {self.p['model_file']} (G(0) = {self.model.dc_gain():.6g} "
                                   f"{self.model.output_unit}/{self.model.input_unit}), period "
                                   f"{self.learning.p} samples, no preview latency")
            self.diag.set_value("preview_samples", 0)
            return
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
        if "mode" in changed and (changed["mode"] in ITERATIVE_MODES) != (self.learning is not None):
            return SetParametersResult(successful=False, reason="switching between 'iterative' and the FIR modes at "
                                       "run time is not supported; restart the node with the new mode")
        if self.learning is not None:
            other = set(changed) - set(ILC_RUNTIME) - {"output_voltage_limit", "output_current_limit",
                                                       "load_capacitance_f", "limit_check_samples"}
            if other:
                return SetParametersResult(successful=False, reason=f"{sorted(other)} cannot change while the "
                                           "iterative mode streams (restart the node)")
            if "ilc_learning_enabled" in changed:
                self.learning.learning_enabled = bool(changed["ilc_learning_enabled"])
                lr = self.learning.learner
                if lr is not None:
                    if not changed["ilc_learning_enabled"]:
                        lr.stopped, lr.stop_reason = True, "learning_disabled"
                    elif lr.stop_reason == "learning_disabled":
                        lr.stopped, lr.stop_reason, lr.stall = False, "", 0
            self.p.update(changed)
            return SetParametersResult(successful=True)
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
        if self.learning is not None:
            outs, events = self.learning.push_desired(first, samples_of(msg)[verdict.skip:])
            self._handle_events(events)
            for out_first, u in outs:
                self._publish_u(out_first, u, msg.header.frame_id)
            return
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
        self._publish_u(out_first, u, msg.header.frame_id)

    def _publish_u(self, out_first: int, u: np.ndarray, frame_id: str) -> None:
        self.pub.publish(waveform_msg(out_first, u, self.p["sample_rate_hz"], "voltage", "V",
                                      stamp=self.get_clock().now().to_msg(), frame_id=frame_id))
        self.blocks_out += 1
        self._check_limits(u)
        self.diag.set_value("blocks_out", self.blocks_out)
        self.diag.publish()

    def _check_limits(self, u: np.ndarray) -> None:
        # Every output sample is checked once, in stretches, with the sample before each stretch
        # (a step across the boundary counts too).
        self.recent.append(u)
        self._recent_n += len(u)
        if self._recent_n < self.p["limit_check_samples"]:
            return
        stretch = np.concatenate([self._last_u, *self.recent])
        self._last_u, self.recent, self._recent_n = stretch[-1:], [], 0
        pred = stream_peaks(stretch, self.p["sample_rate_hz"], self.model.amplifier_gain,
                            voltage_limit_v=self.p["output_voltage_limit"],
                            current_limit_a=self.p["output_current_limit"],
                            load_capacitance_f=self.p["load_capacitance_f"], drive=self.model.drive)
        self.diag.set_value("predicted_peak_input_v", f"{pred['peak_input_v']:.4g}")
        if pred.get("warning"):
            self.diag.event("saturation_predicted", pred["warning"], DiagnosticStatus.WARN)


def main(args=None) -> int:
    return run_node(Feedforward, "feedforward", args)


if __name__ == "__main__":
    raise SystemExit(main())
