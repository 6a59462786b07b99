"""``trajectory_generator``: streams ``desired_position`` blocks on the shared sample clock.

Publishes ``desired_position`` [um] (piezo_msgs/Waveform) and, latched, ``trajectory``
(piezo_msgs/TrajectoryInfo): kind, frequency, period and the sample from which it holds, at start
and after every run-time change, so that the tracking monitor and the iterative feedforward follow
the generator without being told the frequency. The work is
:class:`piezo_feedforward.generator.GeneratorCore`; this node does ROS.

It starts once ``desired_position`` has ``wait_for_subscribers`` readers and each topic of
``wait_for_topics`` has its readers, and says every few seconds what it is still waiting for.
Pacing: ``realtime: true`` runs ``lead_s`` ahead of the wall clock (and skips ahead after a stall
longer than ``max_lag_s``); ``realtime: false`` runs as fast as the graph allows with at most
``max_blocks_ahead`` blocks in flight. Trajectory parameters change at run time with
``ros2 param set`` (cross-faded over ``transition_s``); the others are fixed while streaming.
"""

from __future__ import annotations

import time

from piezo_model.parameters import GENERATOR, validate_all
from piezo_waveform import OK, WARN
from piezo_waveform.ros_glue import (
    DiagnosticsReporter,
    ParameterHandler,
    latched_qos,
    run_node,
    subscribe_waveform,
    waveform_msg,
    waveform_qos,
)
from rclpy.node import Node

from piezo_feedforward.generator import TRAJECTORY_PARAMS, GeneratorCore, build_trajectory, parse_topic_counts
from piezo_feedforward.raster import RASTER_KINDS
from piezo_msgs.msg import TrajectoryInfo, Waveform

WAIT_WARN_S = 30.0  # a wait this long is a warning on /diagnostics [s]
WAIT_REPORT_S = 3.0


class TrajectoryGenerator(Node):
    """Publishes contiguous ``desired_position`` blocks [um] and the trajectory's description."""

    def __init__(self):
        super().__init__("trajectory_generator")
        self.params = ParameterHandler(self, GENERATOR, self._validate, self._apply)
        v = self.params.values
        reasons = validate_all(GENERATOR, v)
        if reasons:
            raise ValueError("; ".join(reasons))
        start = v["start_sample"]
        if start < 0:  # a restart resumes on the clock: downstream sees a gap rather than a rewind
            start = self._clock_index()
        self.core = GeneratorCore(v, start)  # refuses bad trajectory parameters before anything runs
        self.wait_topics = parse_topic_counts(v["wait_for_topics"])
        self.pub = self.create_publisher(Waveform, "desired_position", waveform_qos())
        self.info_pub = self.create_publisher(TrajectoryInfo, "trajectory", latched_qos())
        self.diag = DiagnosticsReporter(self, "trajectory_generator")
        self.started = False
        self.finished = False
        self._matched_at = None
        self._wait_since = time.monotonic()
        self._last_wait_report = 0.0
        if not v["realtime"] and v["max_blocks_ahead"] > 0:
            subscribe_waveform(self, "measured_position", self._on_measured, self.diag)
        # Real time: two ticks per block period. Batch: the measured stream drives the pace
        # (_on_measured); the timer only starts the stream and tops it up.
        period = self.core.block / self.core.fs / 2 if v["realtime"] else 0.01
        self.timer = self.create_timer(period, self._tick)
        # The latched description goes out on the first tick, not here: nothing is published
        # before run_node's check for a second graph has passed.
        self._info_sent = False
        what = f"{v['trajectory']} at {v['frequency_hz']} Hz, +-{v['amplitude_um']} um"
        if v["trajectory"] in RASTER_KINDS:
            what = (f"{v['trajectory']}: {v['raster_lines']} lines at {v['raster_line_rate_hz']} Hz, "
                    f"{v['raster_scan_size_um']} um about {v['raster_offset_um']} um, frame of "
                    f"{self.core.describe().period_samples} samples")
        self.get_logger().info(f"{what}, {self.core.fs:.0f} S/s in blocks of {self.core.block}, "
                               f"{'real time' if v['realtime'] else 'batch'}, from sample {start}")

    def _clock_index(self) -> int:
        """The wall clock as a sample index, on the block grid."""
        v = self.params.values
        return int(time.time() * v["sample_rate_hz"]) // v["block_size"] * v["block_size"]

    # ---------------------------------------------------------------- parameters
    def _validate(self, changes: dict) -> str | None:
        reasons = validate_all(GENERATOR, changes)
        if reasons:
            return "; ".join(reasons)
        fixed = self.params.refuse_fixed(changes)
        if fixed:
            return fixed
        if "wait_for_topics" in changes:
            try:
                parse_topic_counts(changes["wait_for_topics"])
            except ValueError as exc:
                return str(exc)
        if set(changes) & set(TRAJECTORY_PARAMS):
            trial = dict(self.core.params)
            trial.update(changes)
            try:
                build_trajectory(trial)
            except (ValueError, OSError) as exc:
                return str(exc)
        return None

    def _apply(self, changes: dict) -> None:
        if "wait_for_topics" in changes:
            self.wait_topics = parse_topic_counts(changes["wait_for_topics"])
        traj = {k: v for k, v in changes.items() if k in TRAJECTORY_PARAMS}
        other = {k: v for k, v in changes.items() if k not in TRAJECTORY_PARAMS}
        self.core.params.update(other)
        if traj:
            info = self.core.change(traj)
            self._publish_info()
            self.get_logger().info(f"trajectory changed at sample {info.first_sample}: {traj} (period "
                                   f"{info.period_samples} samples, cross-fade {info.transition_samples})")

    def _publish_info(self) -> None:
        d = self.core.describe()
        msg = TrajectoryInfo(kind=d.kind, sample_rate=d.sample_rate, frequency_hz=d.frequency_hz,
                             period_samples=d.period_samples, first_sample=d.first_sample,
                             transition_samples=d.transition_samples, amplitude_um=d.amplitude_um,
                             offset_um=d.offset_um)
        msg.header.stamp = self.get_clock().now().to_msg()
        self.info_pub.publish(msg)
        self._info_sent = True

    # ------------------------------------------------------------------ stream
    def _on_measured(self, msg: Waveform) -> None:
        # Batch flow control is event driven: each measured block frees credit for one more.
        if not self.core.on_measured(msg.first_sample, len(msg.samples)):
            self.diag.event("measured_ignored", f"measured_position block {msg.first_sample}..+{len(msg.samples)} "
                            f"lies outside the {self.core.first_sample}..{self.core.next_sample} sent; flow control "
                            "ignores it", WARN)
        self._tick()

    def _waiting_for(self) -> list[str]:
        v = self.params.values
        missing = []
        have = self.pub.get_subscription_count()
        if have < v["wait_for_subscribers"]:
            missing.append(f"desired_position: {have} of {v['wait_for_subscribers']} readers")
        for topic, n in self.wait_topics:
            have = self.count_subscribers(topic)
            if have < n:
                missing.append(f"{topic}: {have} of {n} readers")
        return missing

    def _ready(self) -> bool:
        if self.started:
            return True
        missing = self._waiting_for()
        now = time.monotonic()
        if missing:
            self._matched_at = None
            if now - self._last_wait_report >= WAIT_REPORT_S and now - self._wait_since >= WAIT_REPORT_S:
                self._last_wait_report = now
                text = "; ".join(missing)
                waited = now - self._wait_since
                self.get_logger().info(f"waiting {waited:.0f} s for readers: {text}")
                # Waiting is what a graph does while it starts; only a long wait is a warning.
                self.diag.condition(WARN if waited >= WAIT_WARN_S else OK, f"waiting for readers: {text}")
            return False
        if self._matched_at is None:  # matched: give the other side's discovery a moment to complete
            self._matched_at = now + 0.3
        if now < self._matched_at:
            return False
        self.started = True
        if self.params.values["start_sample"] < 0:
            # On the wall clock from the moment it streams (a restart continues ahead of where it stopped).
            self.core.rebase(self._clock_index())
            self._publish_info()
        self.core.start(now)
        self.diag.condition(message="")
        self.get_logger().info(f"streaming from sample {self.core.next_sample}")
        return True

    def _tick(self) -> None:
        if not self._info_sent:
            self._publish_info()
        if self.finished or not self._ready():
            return
        if self.params.values["realtime"]:
            n, skipped = self.core.due_realtime(time.monotonic())
            if skipped:
                self.diag.event("skipped_ahead", f"{skipped} samples ({skipped / self.core.fs:.3f} s) behind schedule "
                                f"after a stall: resumed at sample {self.core.next_sample} (real time: the past is "
                                "not sent)", WARN, skipped)
        else:
            n = self.core.due_batch()
        for _ in range(n):
            block = self.core.next_block()
            if block is None:
                self.finished = True
                self.timer.cancel()
                self.get_logger().info(f"done: {self.core.blocks_sent} blocks, "
                                       f"{self.core.next_sample - self.core.first_sample} samples")
                break
            first, y = block
            self.pub.publish(waveform_msg(first, y, self.core.fs, "position", "um",
                                          stamp=self.get_clock().now().to_msg(),
                                          frame_id=self.params.values["frame_id"]))
        self.diag.set_value("blocks_sent", self.core.blocks_sent)
        self.diag.set_value("next_sample", self.core.next_sample)
        self.diag.publish()


def main(args=None) -> int:
    return run_node(TrajectoryGenerator, "trajectory_generator", args)


if __name__ == "__main__":
    raise SystemExit(main())
