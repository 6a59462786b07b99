"""``tube_sim``: the simulated tube actuator and position sensor behind a DAQ, a managed node.

Subscribes ``drive`` (voltage across the piezo [V] or charge into it [C]), publishes
``measured_position`` [um] with the drive's indices: ``measured_position[n]`` is sampled while
``drive[n]`` is put out, so it reflects the drive up to n - 1 (the tube's model is strictly proper
after the hold). The work is :class:`piezo_plant_sim.core.TubeSimCore` (and, in real time,
:class:`piezo_plant_sim.core.DaqFifo`); this node does ROS.

- ``realtime: false``: each drive block is simulated as soon as it arrives; one measured block
  per drive block, same ``first_sample``.
- ``realtime: true``: a DAQ output FIFO on a wall-time clock (see ``piezo_plant_sim.core``): output
  starts once ``prefill_blocks`` are queued, one transfer of ``block_size`` samples per block period;
  underruns hold the output, late samples are dropped (never played late), and the lead the
  stream keeps ahead of the clock is reported on ``/diagnostics`` (``lead_ms``).

``publish_true_position: true`` adds the output ``true_position`` [um]: the tip's simulated position
before the sensor's noise, low-pass and ADC, with the same ``first_sample`` as each
``measured_position`` block (published right after it). It is the simulation's ground truth, for the
``probe_sim`` node (the height read where the tip really is) and for tests; a real rig has no such
signal, so a DAQ driver has no such topic (its height comes from an AI channel instead). Off by
default: nothing is published and nothing is computed that is not computed anyway.

Bad input (README, "Bad input"): NaN/Inf held at the last finite drive value; absurd finite
values clamped to ``drive_limit_v`` / ``drive_limit_c`` before the tube model; blocks of the wrong
rate, quantity or unit, empty, oversized or already seen are refused; gaps and restarts are
reported and the stream resumes at the new ``first_sample``. Nothing is fatal.
"""

from __future__ import annotations

import time

from piezo_model.parameters import TUBE_SIM, validate_all
from piezo_waveform import ERROR, WARN
from piezo_waveform.ros_glue import (
    DiagnosticsReporter,
    ManagedWaveformNode,
    MatchedPublisher,
    ParameterHandler,
    matched_publisher,
    run_node,
    samples_of,
    waveform_msg,
    waveform_qos,
)
from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn

from piezo_msgs.msg import Waveform
from piezo_plant_sim.core import DaqFifo, TubeSimCore


class TubeSim(ManagedWaveformNode):
    """Tube actuator + inductive sensor + DAQ timing."""

    def __init__(self):
        super().__init__("tube_sim")
        self.params = ParameterHandler(self, TUBE_SIM, self._validate)
        self.diag = DiagnosticsReporter(self, "tube_sim")
        self.core: TubeSimCore | None = None
        self.fifo: DaqFifo | None = None
        self.timer = None
        # The optional ground-truth output (publish_true_position): lifecycle publisher, its hold, its flush timer.
        self._true_lifecycle_pub = None
        self.true_pub: MatchedPublisher | None = None
        self._true_flush_timer = None
        self.blocks_published = 0
        # The DAQ's figures at its latest tick (None until one), formatted only when a status goes out.
        self._lead_s: float | None = None
        self._underrun_samples: int | None = None
        self.diag.provide(self._diag_values)

    def _validate(self, changes: dict) -> str | None:
        return self.refuse_unless_unconfigured(validate_all(TUBE_SIM, changes))

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        v = self.params.values
        try:
            self.core = TubeSimCore(v, self.diag.event)
        except (ValueError, OSError, KeyError) as exc:
            self.get_logger().error(f"configure refused: {exc}")
            self.diag.event("configure_refused", str(exc))
            return TransitionCallbackReturn.FAILURE
        self.open_output("measured_position", v["wait_for_subscribers"])
        if v["publish_true_position"]:
            self._true_lifecycle_pub = self.create_lifecycle_publisher(Waveform, "true_position", waveform_qos())
            self.true_pub = matched_publisher(self, self._true_lifecycle_pub, "true_position",
                                              v["wait_for_subscribers"], self.diag)
            self._true_flush_timer = self.create_timer(0.05, self.true_pub.flush)
        self.get_logger().info(
            f"configured: hysteresis {'on' if v['hysteresis_enabled'] else 'off'}, sensor noise "
            f"{v['sensor_noise_rms']} um rms, {'real time' if v['realtime'] else 'batch'}")
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        v = self.params.values
        self.core.intake.reset()
        if v["realtime"]:
            block = v["block_size"]
            self.fifo = DaqFifo(v["sample_rate_hz"], block, v["prefill_blocks"] * block, v["fifo_blocks"] * block)
            # One tick per transfer period (rcl timers do not drift); each tick puts out every transfer
            # that is due, so the clock keeps its phase. One wake-up per block is CPU the rest of the
            # graph gets (rclpy's executor costs ~0.1 ms per wake-up).
            self.timer = self.create_timer(block / v["sample_rate_hz"], self._daq_tick)
        self.subscribe_input("drive", self._on_drive)
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.unsubscribe_input()
        self._stop_timer()
        self.fifo = None
        return super().on_deactivate(state)

    def release(self) -> None:
        super().release()
        self._stop_timer()
        if self.true_pub is not None:
            self.destroy_timer(self._true_flush_timer)
            self.destroy_lifecycle_publisher(self._true_lifecycle_pub)
            self.true_pub = self._true_lifecycle_pub = self._true_flush_timer = None
        self.core = None

    def _stop_timer(self) -> None:
        if self.timer is not None:
            self.destroy_timer(self.timer)
            self.timer = None

    # ------------------------------------------------------------------ stream
    def _on_drive(self, msg: Waveform) -> None:
        if self.core is None:
            return
        accepted = self.core.accept(msg.first_sample, samples_of(msg), msg.sample_rate, msg.quantity, msg.unit)
        if accepted is None:
            return
        if self.fifo is None:
            self._publish(accepted.first_sample, *self.core.simulate_with_truth(accepted.samples))
            return
        now = time.monotonic()
        before = dict(self.fifo.counts)
        if accepted.verdict.kind == "restart":
            self.fifo.restart()
            self.diag.event("clock_reanchored", f"drive restarted at sample {accepted.first_sample}: the DAQ "
                            "clock starts again after the prefill", WARN)
        verdict = self.fifo.push(accepted.first_sample, accepted.samples, now)
        # A restart (the stream's, or a block beyond the FIFO's horizon) drops what the FIFO still held of
        # the old stream: counted, as the DAQ driver counts it, so that no sample goes unaccounted.
        discarded = self.fifo.counts["restart_discarded_samples"] - before.get("restart_discarded_samples", 0)
        if discarded:
            self.diag.event("restart_discarded", f"{discarded} queued samples of the old stream dropped at the "
                            f"restart at sample {accepted.first_sample}", WARN, discarded)
        if verdict == "late":
            n = self.fifo.counts["late_samples"] - before.get("late_samples", 0)
            self.diag.event("late_dropped", f"{n} samples of block {accepted.first_sample} arrived after their due "
                            "time and were dropped (real time: never played late)", WARN, n)
        elif verdict == "overflow":
            self.diag.event("fifo_overflow", f"block at {accepted.first_sample} dropped: FIFO full", ERROR)
        elif verdict == "reanchored":
            self.diag.event("clock_reanchored", f"block at {accepted.first_sample} lies beyond the FIFO's horizon: "
                            "the DAQ clock starts again after the prefill", WARN)

    def _daq_tick(self) -> None:
        if self.fifo is None or self.core is None:
            return
        now = time.monotonic()
        before = self.fifo.counts["late_samples"]
        for transfer in self.fifo.due(now):
            for first, piece in transfer.segments():
                if isinstance(piece, int):
                    self.core.hold(piece)
                else:
                    self._publish(first, *self.core.simulate_with_truth(piece))
            if transfer.held:
                self.diag.event("underrun", f"DAQ FIFO empty: output held for {transfer.held} samples from sample "
                                f"{transfer.first_sample} ({self.fifo.counts['underruns']} underruns)", WARN)
        late = self.fifo.counts["late_samples"] - before
        if late:
            self.diag.event("late_dropped", f"{late} queued samples passed their due time and were dropped", WARN,
                            late)
        lead = self.fifo.lead_s(now)
        if lead is not None:
            self._lead_s = lead
        self._underrun_samples = self.fifo.counts["underrun_samples"]
        self.diag.publish()

    def _diag_values(self) -> dict:
        values = {"blocks_published": self.blocks_published} if self.blocks_published else {}
        if self._lead_s is not None:
            values["lead_ms"] = f"{1e3 * self._lead_s:.2f}"
        if self._underrun_samples is not None:
            values["underrun_samples"] = self._underrun_samples
        return values

    def _publish(self, first: int, true, measured) -> None:
        stamp = self.get_clock().now().to_msg()
        self.pub.publish(waveform_msg(first, measured, self.core.sample_rate_hz, "position", "um", stamp=stamp))
        if self.true_pub is not None:
            self.true_pub.publish(waveform_msg(first, true, self.core.sample_rate_hz, "position", "um", stamp=stamp))
        self.blocks_published += 1
        if self.fifo is None:
            self.diag.publish()


def main(args=None) -> int:
    return run_node(TubeSim, "tube_sim", args)


if __name__ == "__main__":
    raise SystemExit(main())
