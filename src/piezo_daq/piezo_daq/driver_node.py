"""``daq_driver``: the NI-DAQmx driver, a managed (lifecycle) node in place of ``amplifier`` + ``tube_sim``.

Subscribes ``amplifier_input`` [V] and publishes ``measured_position`` [um], one block per input block
with the same ``first_sample`` and ``sample_rate``: ``measured_position[n]`` is the AI sample taken at
the clock tick that put out ``amplifier_input[n]``, so it reflects the input up to n - 1. Publishes,
latched, ``drive_limits`` (piezo_msgs/DriveLimits: the amplifier's gain and limits from the parameters,
``input_range_v`` = ``ao_range_v``) for the feedforward's saturation check. With ``axes: [/piezo_x,
/piezo_y]`` it does all of this in each namespace, one AO and one AI channel per axis in one AO and
one AI task (one clock). With a ``height_channel`` (an AFM's z signal) it also publishes the height,
read in the same AI task at the same ticks, on ``height_topic`` (default ``/piezo_z/topography``, where
``probe_sim`` publishes it in simulation: quantity ``height``, um), with measured_position's indices:
``topography[n]`` was read with ``measured_position[n]`` of every axis. The work is
:class:`piezo_daq.driver_core.DriverCore` on a :class:`piezo_daq.daqmx_io.DaqmxDevice`; this node does ROS.

Lifecycle: ``configure`` checks the parameters, opens the device (local NI-DAQmx or ``grpc_address``)
and creates the tasks, refusing with the reason (what to install, which device or channel does not
exist, which server cannot be reached, or a ``sample_rate_hz`` the card cannot make: it names the rate
the card runs and the nearest ones it makes exactly; with ``card_rate: follow`` it runs at the card's
rate instead, which every stream it publishes carries); ``activate`` subscribes and starts streaming once the prefill
is there; ``deactivate`` ramps the output to zero within the slew limit (the ramp is measured and
published), stops the tasks and unsubscribes; ``cleanup`` clears the tasks. A fault (underflow, input
overflow, a stalled clock, a device error, a lost server) ramps the output to zero if the device still
answers, reports on ``/diagnostics`` and takes the node to ``inactive``; ``activate`` again restarts
(after a lost server, it reconnects first). SIGINT/SIGTERM deactivate first. Parameters change only
while unconfigured.
"""

from __future__ import annotations

import collections
import dataclasses
import gc

from piezo_model.parameters import validate_all
from piezo_waveform import ERROR, OK, WARN
from piezo_waveform.ros_glue import (
    WAVEFORM_QOS_DEPTH,
    DiagnosticsReporter,
    ManagedWaveformNode,
    MatchedPublisher,
    ParameterHandler,
    drive_limits_msg,
    latched_qos,
    matched_publisher,
    run_node,
    samples_of,
    waveform_msg,
    waveform_qos,
)
from rclpy.duration import Duration
from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn

from piezo_daq.clocks import CardRate
from piezo_daq.daqmx_io import ConfigureError, DaqmxDevice, preload
from piezo_daq.driver_core import DriverCore
from piezo_daq.parameters import DAQ_DRIVER, driver_settings
from piezo_msgs.msg import DriveLimits, Waveform


class DaqDriver(ManagedWaveformNode):
    """One AO task + one AI task on its clock, behind the waveform topics of one or more axes."""

    parameters_fixed_because = "as the tasks are made at configure"

    def __init__(self):
        super().__init__("daq_driver")
        preload()  # before run_node's gc.freeze() (see there); a missing nidaqmx is reported at configure
        self.params = ParameterHandler(self, DAQ_DRIVER, self._validate)
        self.diag = DiagnosticsReporter(self, "daq_driver")
        self.settings = None
        self.device: DaqmxDevice | None = None
        self.core: DriverCore | None = None
        self.outbox: collections.deque = collections.deque()
        self.guard = self.create_guard_condition(self._drain)
        self.outputs: list[MatchedPublisher] = []
        self.height_output: MatchedPublisher | None = None
        self._height_pub = None
        self._lc_pubs = []
        self._limit_pubs = []
        self._subs = []
        self._flush_timer = None
        self._published = []
        self._acked_at = []
        self._behind = []
        self._reconnect = False
        self._fault_pending = False
        self.stats_timer = self.create_timer(1.0, self._stats)

    # ------------------------------------------------------------------ parameters
    def _validate(self, changes: dict) -> str | None:
        if "axes" in changes and changes["axes"] is None:  # declared without a value: the default []
            changes = dict(changes, axes=[])
        return self.refuse_unless_unconfigured(validate_all(DAQ_DRIVER, changes))

    def _topic(self, axis: int, name: str) -> str:
        ns = self.settings.axes[axis]
        return f"{ns}/{name}" if ns else name

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self.settings = driver_settings(self.params.values)
            device = DaqmxDevice(self.settings, task_prefix=f"piezo_daq{self.get_fully_qualified_name()}",
                                 connect_timeout_s=1.5)
            device.open()
            clock = CardRate(self.settings.sample_rate_hz, device.rate_hz, device.timebase_hz)
            if not clock.matches and self.settings.card_rate == "refuse":
                device.close()
                raise ConfigureError(clock.refusal())
        except (ConfigureError, ValueError, OSError) as exc:
            self.get_logger().error(f"configure refused: {exc}")
            self.diag.event("configure_refused", str(exc), ERROR)
            self.diag.condition(ERROR, f"unconfigured: {exc}")
            self.settings = None
            return TransitionCallbackReturn.FAILURE
        if not clock.matches:
            # follow: the streams carry the rate the card runs (measured_position's sample_rate, and the rate
            # amplifier_input must carry); blocks at another rate are refused and reported (bad_rate).
            self.settings = dataclasses.replace(self.settings, sample_rate_hz=clock.made_hz)
            self.get_logger().warning(f"card_rate follow: {clock.describe()}; this driver runs and publishes "
                                      f"{clock.made_hz:.9g} Hz, and takes amplifier_input only at that rate")
        self.device = device
        self.core = DriverCore(self.settings, self._emit, self._report, self._state, emit_height=self._emit_height)
        s = self.settings
        qos = waveform_qos()
        for axis in range(s.n_axes):
            pub = self.create_lifecycle_publisher(Waveform, self._topic(axis, "measured_position"), qos)
            self._lc_pubs.append(pub)
            self.outputs.append(matched_publisher(self, pub, self._topic(axis, "measured_position"),
                                                  s.wait_for_subscribers, self.diag))
            limits = self.create_publisher(DriveLimits, self._topic(axis, "drive_limits"), latched_qos())
            limits.publish(self._limits_msg())
            self._limit_pubs.append(limits)
        if s.has_height:
            self._height_pub = self.create_lifecycle_publisher(Waveform, s.height_topic, qos)
            self.height_output = matched_publisher(self, self._height_pub, s.height_topic,
                                                   s.height_wait_for_subscribers, self.diag)
        self._published = [0] * s.n_axes
        self._acked_at = [0] * s.n_axes
        self._behind = [False] * s.n_axes
        self._flush_timer = self.create_timer(0.05, self._flush)
        self.diag.set_value("sample_clock_hz", f"{clock.made_hz:.6f}")
        self.diag.set_value("requested_rate_hz", f"{clock.requested_hz:.6f}")
        self.diag.set_value("device", device.describe())
        clock_text = f"{clock.made_hz:.9g} Hz" + ("" if clock.matches else
                                                  f" (card_rate follow: requested {clock.requested_hz:.9g} Hz)")
        axes = ", ".join(f"{a or self.get_namespace()}: {ao} -> {ai}"
                         for a, ao, ai in zip(s.axes, s.ao_channels, s.ai_channels))
        self.get_logger().info(f"configured: {device.describe()}, clock {clock_text}, {axes}, +-{s.ao_range_v:g} V "
                               f"out, +-{s.ai_range_v:g} V in ({s.ai_terminal_config}), "
                               f"{s.drive_limits.drive_quantity} drive x{s.drive_limits.gain:g}, "
                               f"{'real time' if s.realtime else 'data-paced'}"
                               + (f", height {s.height_channel} -> {self._height_pub.topic_name} at +-"
                                  f"{s.height_range_v:g} V ({s.height_terminal_config})" if s.has_height else ""))
        self.diag.condition(message="")
        gc.freeze()  # the tasks, channels and stubs live until cleanup: keep the collector's full passes off them
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self._reconnect:
            try:
                self.device.reopen()
            except (ConfigureError, ValueError, OSError) as exc:
                self.get_logger().error(f"activate refused: {exc}")
                self.diag.event("activate_refused", str(exc), ERROR)
                return TransitionCallbackReturn.FAILURE
            self._reconnect = False
        self._fault_pending = False
        self.core.start(self.device)
        for axis in range(self.settings.n_axes):
            self._subs.append(self.create_subscription(Waveform, self._topic(axis, "amplifier_input"),
                                                       lambda msg, a=axis: self._on_input(a, msg), waveform_qos()))
        # (Not a diagnostics condition: rclpy refuses one call site logging at two severities, and
        # DiagnosticsReporter.condition logs every level from one line; faults use it at ERROR only.)
        self.diag.set_value("state", "waiting")
        self.get_logger().info(f"active: waiting for {self.settings.prefill_blocks} blocks of amplifier_input on "
                               "every axis")
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        for sub in self._subs:
            self.destroy_subscription(sub)
        self._subs = []
        s = self.settings
        timeout = max(10.0, 4 * (2 * s.prefill_blocks + 8) * s.block_period_s + 2 * s.io_timeout_s)
        if not self.core.stop(timeout):
            self.diag.event("stop_timeout", f"the I/O thread did not finish within {timeout:.1f} s", ERROR)
        self._drain()  # the ramp's measured blocks leave while the publishers are still enabled
        self._flush()
        fault = self.core.outcome
        if fault is None:
            ramped = self.core.snapshot().get("ramps", 0)
            self.get_logger().info("deactivated: output ramped to 0 V, tasks stopped" if ramped else
                                   "deactivated before the stream started: nothing was written")
            self.diag.condition(message="")
        elif not fault.alive:
            self._reconnect = True
        self._stats(force=True)
        return super().on_deactivate(state)

    def release(self) -> None:
        super().release()
        for sub in self._subs:
            self.destroy_subscription(sub)
        self._subs = []
        if self._flush_timer is not None:
            self.destroy_timer(self._flush_timer)
            self._flush_timer = None
        for pub in self._lc_pubs:
            self.destroy_lifecycle_publisher(pub)
        for pub in self._limit_pubs:
            self.destroy_publisher(pub)
        self._lc_pubs, self._limit_pubs, self.outputs = [], [], []
        if self._height_pub is not None:
            self.destroy_lifecycle_publisher(self._height_pub)
        self._height_pub = self.height_output = None
        if self.core is not None and self.core.running:
            self.core.stop()
        if self.device is not None:
            self.device.close()
        self.device = self.core = self.settings = None

    def prepare_stop(self) -> None:
        super().prepare_stop()  # an active node deactivates: ramp to zero
        for pub in self._lc_pubs + ([self._height_pub] if self._height_pub is not None else []):
            pub.wait_for_all_acked(Duration(seconds=1.0))

    # ------------------------------------------------------------------ from the I/O thread
    def _emit(self, axis: int, first: int, position_um) -> None:
        self.outbox.append(("block", axis, first, position_um))
        self.guard.trigger()

    def _emit_height(self, first: int, height_um) -> None:
        self.outbox.append(("height", first, height_um))
        self.guard.trigger()

    def _report(self, kind: str, detail: str, level: int, count: int) -> None:
        self.outbox.append(("event", kind, detail, level, count))
        self.guard.trigger()

    def _state(self, name: str, detail: str) -> None:
        self.outbox.append(("state", name, detail))
        self.guard.trigger()

    def _drain(self) -> None:
        if len(self.outbox) > 256:
            self.diag.event("publish_backlog", f"{len(self.outbox)} items wait to be published: the node's executor "
                            "falls behind the I/O thread", WARN)
        while self.outbox:
            item = self.outbox.popleft()
            if item[0] == "block":
                _, axis, first, samples = item
                if axis < len(self.outputs):
                    self.outputs[axis].publish(waveform_msg(first, samples, self.settings.sample_rate_hz, "position",
                                                            "um", stamp=self.get_clock().now().to_msg()))
                    self._published[axis] += 1
            elif item[0] == "height":
                if self.height_output is not None:
                    self.height_output.publish(waveform_msg(item[1], item[2], self.settings.sample_rate_hz, "height",
                                                            "um", stamp=self.get_clock().now().to_msg()))
            elif item[0] == "event":
                _, kind, detail, level, count = item
                if level == OK:
                    self.get_logger().info(f"{kind}: {detail}")
                else:
                    self.diag.event(kind, detail, level, count)
            else:
                self._on_state(item[1], item[2])
        if self._fault_pending and self.lifecycle_state == "active":
            self._fault_pending = False
            self.trigger_deactivate()

    def _on_state(self, name: str, detail: str) -> None:
        self.diag.set_value("state", name)
        if name == "running":
            self.diag.condition(message="")
            self.get_logger().info(f"streaming: {detail}")
        elif name == "fault":
            self._fault_pending = True
            self.diag.set_value("fault", detail)
            self.diag.condition(ERROR, f"fault, inactive: {detail}; activate to restart")

    def _flush(self) -> None:
        for out in self.outputs:
            out.flush()
        if self.height_output is not None:
            self.height_output.flush()

    # ------------------------------------------------------------------ input and health
    def _on_input(self, axis: int, msg: Waveform) -> None:
        if self.core is not None:
            self.core.accept(axis, msg.first_sample, samples_of(msg), msg.sample_rate, msg.quantity, msg.unit)

    def _stats(self, force: bool = False) -> None:
        if self.core is None:
            return
        snap = self.core.snapshot()
        for key in ("blocks_written", "blocks_measured", "hold_blocks", "partial_blocks", "ramps", "reanchors"):
            self.diag.set_value(key, snap.get(key, 0))
        if self.settings.has_height:
            self.diag.set_value("height_blocks", snap.get("height_blocks", 0))
        for key in ("held_samples", "clipped_samples", "late_samples", "last_written_v", "blocks_in"):
            if key in snap:
                self.diag.set_value(key, " ".join(f"{x:.6g}" if isinstance(x, float) else str(x) for x in snap[key]))
        self.diag.set_value("state", snap.get("state", "idle"))
        # A reader that falls behind: blocks published since its last acknowledgement of everything.
        for axis, pub in enumerate(self._lc_pubs):
            if pub.wait_for_all_acked(Duration(seconds=0)):
                self._acked_at[axis] = self._published[axis]
                self._behind[axis] = False
                continue
            backlog = self._published[axis] - self._acked_at[axis]
            if backlog > WAVEFORM_QOS_DEPTH // 2 and not self._behind[axis]:
                self._behind[axis] = True
                self.diag.event("reader_behind", f"a reader of {pub.topic_name} has not acknowledged the last "
                                f"{backlog} blocks; beyond {WAVEFORM_QOS_DEPTH} (the QoS depth) it loses blocks", WARN)
        if self.outputs:
            self.diag.set_value("unmatched_dropped", sum(o.dropped for o in self.outputs)
                                + (self.height_output.dropped if self.height_output is not None else 0))
        self.diag.publish(force=force)

    def _limits_msg(self) -> DriveLimits:
        return drive_limits_msg(self.settings.drive_limits, self.get_clock().now().to_msg())


def main(args=None) -> int:
    return run_node(DaqDriver, "daq_driver", args)


if __name__ == "__main__":
    raise SystemExit(main())
