"""``amplifier``: the piezo amplifier emulation, a managed (lifecycle) node like a driver.

Subscribes ``amplifier_input`` [V] (the DAQ's output voltage), publishes ``drive``: the
voltage across the piezo [V] (``drive_mode: voltage``) or the charge into it [C]
(``charge``, ``charge_dc_accurate``), one block per input block with the same
``first_sample``.

Lifecycle: ``configure`` loads the model and validates parameters; ``activate`` starts
output; ``deactivate`` ramps the output to zero within the slew limit and stops;
``cleanup``/``shutdown`` release everything.
"""

from __future__ import annotations

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from piezo_feedforward.lti_model import load_model
from piezo_waveform import BlockSequencer
from piezo_waveform.ros_glue import (
    DiagnosticsReporter,
    ManagedWaveformNode,
    declare_parameters,
    run_node,
    samples_of,
    waveform_msg,
)
from rcl_interfaces.msg import SetParametersResult
from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn

from piezo_charge_amp.amplifiers import DRIVE_MODES, AmplifierLimits, make_amplifier
from piezo_msgs.msg import Waveform

MODEL_FOR_DRIVE = {"voltage": "table1_voltage", "charge": "table2_charge", "charge_dc_accurate": "table2_charge"}

PARAMETERS = {
    "drive_mode": ("voltage", "voltage | charge (classic, Fig. 1(a)) | charge_dc_accurate (Fig. 1(b))"),
    "model_file": ("", "Model file whose `amplifier` section gives gain and bandwidth poles; '' picks Table 1 "
                   "(voltage) or Table 2 (charge modes)"),
    "sample_rate_hz": (63000.0, "Expected sample rate of amplifier_input [Hz]", (1.0e3, 1.0e7)),
    "output_voltage_limit": (300.0, "Largest voltage the amplifier puts across the piezo [V]", (1.0, 5000.0)),
    "output_current_limit": (0.1, "Largest current into the piezo [A] (slew limit = I / C_L)", (1.0e-6, 100.0)),
    "load_capacitance_f": (15e-9, "Piezo capacitance C_L [F]", (1.0e-12, 1.0e-3)),
    "load_resistance_ohm": (10.0e6, "Leakage resistance R_L of eq. 2 [ohm] (charge modes)", (1.0, 1.0e15)),
    "time_constant_mismatch": (0.0, "DC-accurate amplifier: C_s R_s / (C_L R_L) - 1 (eq. 4; 0 gives eq. 5)",
                               (-0.99, 100.0)),
    "max_block_samples": (1 << 20, "Larger input blocks are refused", (1, 1 << 26)),
    "wait_for_subscribers": (1, "Hold the first blocks until drive has this many subscriptions", (0, 100)),
}


class Amplifier(ManagedWaveformNode):
    """Voltage / charge amplifier emulation with enforced voltage, current and slew limits."""

    def __init__(self):
        super().__init__("amplifier")
        self.p = declare_parameters(self, PARAMETERS)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.model = None
        self.active = False
        self.diag = DiagnosticsReporter(self, "amplifier")

    # ---------------------------------------------------------------- lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self._build()
        except (ValueError, OSError) as exc:
            self.get_logger().error(f"configure refused: {exc}")
            return TransitionCallbackReturn.FAILURE
        self.open_output("drive", self.p["wait_for_subscribers"])
        self.get_logger().info(f"configured: {self.p['drive_mode']} from {self.model_name}, "
                               f"limits {self.p['output_voltage_limit']} V / {self.p['output_current_limit']} A")
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = True
        self.seq.reset()
        self.subscribe_input("amplifier_input", self._on_input)
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        # Ramp to zero within the slew limit before the output stops.
        if self.seq.expected is not None:
            ramp = self.amp.ramp_to_zero(n_max=int(self.p["sample_rate_hz"]))
            if len(ramp):
                self.pub.publish(self._msg(self.seq.expected, ramp))
                self.seq.expected += len(ramp)
        self.active = False
        self.unsubscribe_input()
        return super().on_deactivate(state)

    def release(self) -> None:
        super().release()
        self.active = False

    # ------------------------------------------------------------------ model
    def _build(self) -> None:
        mode = self.p["drive_mode"]
        if mode not in DRIVE_MODES:
            raise ValueError(f"drive_mode must be one of {DRIVE_MODES}, got {mode!r}")
        self.model_name = self.p["model_file"] or MODEL_FOR_DRIVE[mode]
        self.model = load_model(self.model_name)
        limits = AmplifierLimits(output_voltage_limit_v=self.p["output_voltage_limit"],
                                 output_current_limit_a=self.p["output_current_limit"],
                                 load_capacitance_f=self.p["load_capacitance_f"])
        extra = {}
        if mode != "voltage":
            extra["load_resistance_ohm"] = self.p["load_resistance_ohm"]
        if mode == "charge_dc_accurate":
            extra["time_constant_mismatch"] = self.p["time_constant_mismatch"]
        self.amp = make_amplifier(mode, self.model, self.p["sample_rate_hz"], limits, **extra)
        self.seq = BlockSequencer(self.p["sample_rate_hz"], {"voltage": {"V"}},
                                  max_block_samples=self.p["max_block_samples"])
        self.totals = {"voltage_clipped": 0, "current_clipped": 0, "nonfinite_replaced": 0, "input_clipped": 0}

    def _on_set_parameters(self, params) -> SetParametersResult:
        for p in params:
            if p.name == "drive_mode" and p.value not in DRIVE_MODES:
                return SetParametersResult(successful=False, reason=f"drive_mode must be one of {DRIVE_MODES}")
        if self.model is not None and any(p.name in PARAMETERS for p in params):
            return SetParametersResult(successful=False,
                                       reason="amplifier parameters change only while unconfigured "
                                       "(deactivate and clean up first), as on real hardware")
        self.p.update({p.name: p.value for p in params})
        return SetParametersResult(successful=True)

    # ---------------------------------------------------------------- stream
    def _msg(self, first_sample: int, out: np.ndarray) -> Waveform:
        return waveform_msg(first_sample, out, self.p["sample_rate_hz"], self.amp.output_quantity,
                            self.amp.output_unit, stamp=self.get_clock().now().to_msg())

    def _on_input(self, msg: Waveform) -> None:
        if not self.active:
            return
        verdict = self.seq.check(msg.first_sample, len(msg.samples), msg.sample_rate, msg.quantity, msg.unit)
        if verdict.kind not in ("ok", "first"):
            level = DiagnosticStatus.WARN if verdict.accept else DiagnosticStatus.ERROR
            self.diag.event(verdict.kind, verdict.detail, level)
        if not verdict.accept:
            return
        u = samples_of(msg)[verdict.skip:]
        out, stats = self.amp.process(u)
        for key in self.totals:
            value = getattr(stats, key)
            if value:
                self.totals[key] += value
                self.diag.event(key, f"{value} samples in block {msg.first_sample} "
                                f"({self.totals[key]} so far)", DiagnosticStatus.WARN, count=value)
        self.pub.publish(self._msg(msg.first_sample + verdict.skip, out))
        for key, value in self.totals.items():
            self.diag.set_value(f"total_{key}", value)
        self.diag.publish()


def main(args=None) -> int:
    return run_node(Amplifier, "amplifier", args)


if __name__ == "__main__":
    raise SystemExit(main())
