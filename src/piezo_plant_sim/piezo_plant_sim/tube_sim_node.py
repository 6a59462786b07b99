"""``tube_sim``: the simulated tube actuator and position sensor behind a DAQ, a managed node.

Subscribes ``drive`` (voltage across the piezo [V] or charge into it [C]), publishes
``measured_position`` [um]: exactly one block per accepted drive block, with the same
``first_sample``, as a DAQ that samples its input on the output's clock.

- ``realtime: false``: each drive block is simulated as soon as it arrives.
- ``realtime: true``: a DAQ output FIFO. Output starts once ``prefill_blocks`` blocks
  are queued, then one block is consumed per block period of wall time. If the FIFO is
  empty when a block is due, that is an underrun: the output holds its last value for
  one block period (the tube keeps moving under the held drive, nothing jumps), no
  measured block is published for it, and ``/diagnostics`` counts it.

Bad input (see the README table): non-finite samples are replaced by the last finite
drive value; blocks of the wrong rate, quantity or unit, empty, oversized or already
seen are refused; gaps and restarts are reported and the stream resumes at the new
``first_sample``. Nothing is fatal, and no later block is lost.
"""

from __future__ import annotations

import collections
import time
from pathlib import Path

import numpy as np
import yaml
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

from piezo_msgs.msg import Waveform
from piezo_plant_sim.sensor import InductiveSensor
from piezo_plant_sim.tube import TubeActuator, default_hysteresis_config

TRUTH_FOR_QUANTITY = {"voltage": "table1_voltage", "charge": "table2_charge"}
UNIT_FOR_QUANTITY = {"voltage": "V", "charge": "C"}

PARAMETERS = {
    "sample_rate_hz": (63000.0, "Expected sample rate of drive [Hz]", (1.0e3, 1.0e7)),
    "truth_model": ("", "Model file of the simulated truth; '' uses Table 1 for voltage drive and Table 2 for "
                    "charge drive"),
    "truth_resonance_shift": (0.0, "Relative shift of the truth's lightly damped mode and zero frequencies",
                              (-0.5, 1.0)),
    "truth_damping_scale": (1.0, "Factor on the truth's modal damping ratios", (0.01, 100.0)),
    "truth_gain_error": (0.0, "Relative error of the truth's DC gain", (-0.9, 10.0)),
    "hysteresis_enabled": (True, "Simulate the rate-independent hysteresis (false: linear studies)"),
    "hysteresis_file": ("", "Prandtl-Ishlinskii parameters (YAML); '' uses the shipped calibration"),
    "sensor_noise_rms": (0.02, "Sensor noise, rms over the full sample-rate bandwidth [um]", (0.0, 10.0)),
    "sensor_bandwidth_hz": (0.0, "Extra first-order sensor roll-off [Hz]; 0 = none (Tables 1-2 already include "
                            "the sensor)", (0.0, 1.0e7)),
    "adc_bits": (16, "ADC resolution [bits]; 0 = no quantisation", (0, 32)),
    "adc_full_scale_um": (10.0, "ADC input range is +-this [um]", (1.0e-3, 1.0e6)),
    "seed": (1, "Seed of the sensor noise (runs are reproducible)", (0, 2**31 - 1)),
    "realtime": (False, "Behave like a DAQ with an output FIFO paced by the wall clock"),
    "prefill_blocks": (4, "Real-time mode: blocks queued before output starts", (1, 1 << 16)),
    "block_period_samples": (1024, "Real-time mode: samples consumed per tick (the DAQ's transfer size)",
                             (16, 1 << 20)),
    "max_block_samples": (1 << 20, "Larger drive blocks are refused", (1, 1 << 26)),
    "wait_for_subscribers": (1, "Hold the first blocks until measured_position has this many subscriptions",
                             (0, 100)),
    "fifo_blocks": (4096, "Real-time mode: FIFO capacity in blocks (overflow drops the newest, reported)",
                    (1, 1 << 20)),
}


class TubeSim(ManagedWaveformNode):
    """Tube actuator + inductive sensor + DAQ timing."""

    def __init__(self):
        super().__init__("tube_sim")
        self.p = declare_parameters(self, PARAMETERS)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.configured = False
        self.active = False
        self.timer = None
        self.diag = DiagnosticsReporter(self, "tube_sim")

    # ---------------------------------------------------------------- lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self._build()
        except (ValueError, OSError, KeyError) as exc:
            self.get_logger().error(f"configure refused: {exc}")
            return TransitionCallbackReturn.FAILURE
        self.open_output("measured_position", self.p["wait_for_subscribers"])
        self.configured = True
        self.get_logger().info(
            f"configured: hysteresis {'on' if self.p['hysteresis_enabled'] else 'off'}, sensor noise "
            f"{self.p['sensor_noise_rms']} um rms, {'real time' if self.p['realtime'] else 'batch'}")
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = True
        self.seq.reset()
        self.subscribe_input("drive", self._on_drive)
        if self.p["realtime"]:
            self.block_period_s = self.p["block_period_samples"] / self.p["sample_rate_hz"]
            self.next_due = None
            # One tick per block period (rcl timers do not drift): each tick consumes every
            # block that is due, so the clock keeps its phase. A block is taken up to a quarter
            # period before its due time, so that a tick a hair early does not skip a period.
            # The FIFO prefill absorbs the jitter; one wake-up per block, not two, is CPU the
            # rest of the graph gets (rclpy's executor costs ~0.1 ms per wake-up).
            self.timer = self.create_timer(self.block_period_s, self._daq_tick)
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        self.unsubscribe_input()
        if self.timer is not None:
            self.destroy_timer(self.timer)
            self.timer = None
        self.fifo.clear()
        return super().on_deactivate(state)

    def release(self) -> None:
        super().release()
        if self.timer is not None:
            self.destroy_timer(self.timer)
            self.timer = None
        self.configured = False
        self.active = False

    def _on_set_parameters(self, params) -> SetParametersResult:
        if self.configured and any(p.name in PARAMETERS for p in params):
            return SetParametersResult(successful=False,
                                       reason="simulator parameters change only while unconfigured (cleanup first)")
        self.p.update({p.name: p.value for p in params})
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ model
    def _build(self) -> None:
        fs = self.p["sample_rate_hz"]
        hysteresis = (yaml.safe_load(Path(self.p["hysteresis_file"]).read_text()) if self.p["hysteresis_file"]
                      else default_hysteresis_config())
        self.actuators = {}
        for quantity, default_truth in TRUTH_FOR_QUANTITY.items():
            truth = load_model(self.p["truth_model"] or default_truth).perturbed(
                resonance_shift=self.p["truth_resonance_shift"], damping_scale=self.p["truth_damping_scale"],
                gain_error=self.p["truth_gain_error"])
            self.actuators[quantity] = TubeActuator(truth, fs, hysteresis_enabled=self.p["hysteresis_enabled"],
                                                    hysteresis_config=hysteresis)
        self.sensor = InductiveSensor(noise_rms_um=self.p["sensor_noise_rms"],
                                      bandwidth_hz=self.p["sensor_bandwidth_hz"], adc_bits=self.p["adc_bits"],
                                      adc_full_scale_um=self.p["adc_full_scale_um"], seed=self.p["seed"],
                                      sample_rate_hz=fs)
        self.seq = BlockSequencer(fs, {q: {u} for q, u in UNIT_FOR_QUANTITY.items()},
                                  max_block_samples=self.p["max_block_samples"])
        self.quantity = None
        self.last_drive = 0.0
        self.fifo = collections.deque()
        self.counts = collections.Counter()

    # ---------------------------------------------------------------- stream
    def _on_drive(self, msg: Waveform) -> None:
        if not self.active:
            return
        # The stream's quantity is fixed by its first block; a switch (voltage <-> charge) is
        # refused before the sequencer sees the block, so the expected position is untouched.
        if self.quantity is not None and msg.quantity != self.quantity and msg.quantity in UNIT_FOR_QUANTITY:
            self.diag.event("bad_kind", f"block at {msg.first_sample} is {msg.quantity}, the stream is "
                            f"{self.quantity}", DiagnosticStatus.ERROR)
            return
        verdict = self.seq.check(msg.first_sample, len(msg.samples), msg.sample_rate, msg.quantity, msg.unit)
        if verdict.kind not in ("ok", "first"):
            self.diag.event(verdict.kind, verdict.detail,
                            DiagnosticStatus.WARN if verdict.accept else DiagnosticStatus.ERROR)
        if not verdict.accept:
            return
        self.quantity = msg.quantity
        drive = np.array(samples_of(msg)[verdict.skip:], dtype=float)
        bad = ~np.isfinite(drive)
        if bad.any():
            # Hold the last finite value: the DAQ never outputs NaN.
            idx = np.where(bad, 0, np.arange(len(drive)))
            np.maximum.accumulate(idx, out=idx)
            filled = drive[idx]
            filled[: np.argmax(~bad) if (~bad).any() else len(drive)] = self.last_drive
            drive = np.where(bad, filled, drive)
            self.diag.event("nonfinite_drive", f"{int(bad.sum())} non-finite samples in block {msg.first_sample} "
                            "replaced by the last finite value", DiagnosticStatus.ERROR, count=int(bad.sum()))
        first = msg.first_sample + verdict.skip
        if self.p["realtime"]:
            if len(self.fifo) >= self.p["fifo_blocks"]:
                self.diag.event("fifo_overflow", f"block at {first} dropped: FIFO full", DiagnosticStatus.ERROR)
                return
            self.fifo.append((first, drive))
        else:
            self._simulate_and_publish(first, drive)

    def _simulate(self, drive: np.ndarray) -> np.ndarray:
        position = self.actuators[self.quantity].process(drive)
        self.last_drive = float(drive[-1])
        return self.sensor.process(position)

    def _simulate_and_publish(self, first: int, drive: np.ndarray) -> None:
        measured = self._simulate(drive)
        self.pub.publish(waveform_msg(first, measured, self.p["sample_rate_hz"], "position", "um",
                                      stamp=self.get_clock().now().to_msg()))
        self.counts["blocks"] += 1
        self.diag.set_value("blocks_published", self.counts["blocks"])
        self.diag.set_value("underruns", self.counts["underruns"])
        self.diag.publish()

    def _daq_tick(self) -> None:
        now = time.monotonic()
        if self.next_due is None:
            if len(self.fifo) < self.p["prefill_blocks"]:
                return
            self.next_due = now
        while now >= self.next_due - 0.25 * self.block_period_s:
            if self.fifo:
                first, drive = self.fifo.popleft()
                self._simulate_and_publish(first, drive)
                self.next_due += len(drive) / self.p["sample_rate_hz"]
            else:
                # Underrun: the DAQ holds its output for one transfer.
                n = self.p["block_period_samples"]
                if self.quantity is not None:
                    self._simulate(np.full(n, self.last_drive))
                self.counts["underruns"] += 1
                self.diag.event("underrun", f"DAQ FIFO empty, output held for {n} samples "
                                f"({self.counts['underruns']} underruns)", DiagnosticStatus.WARN)
                self.next_due += self.block_period_s


def main(args=None) -> int:
    return run_node(TubeSim, "tube_sim", args)


if __name__ == "__main__":
    raise SystemExit(main())
