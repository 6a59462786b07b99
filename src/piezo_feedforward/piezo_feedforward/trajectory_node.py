"""``trajectory_generator``: streams ``desired_position`` blocks on the shared sample clock.

Every block is a pure function of its sample indices (:mod:`piezo_feedforward.trajectories`),
so blocks are contiguous by construction and a restart resumes the same waveform.

Pacing:
- ``realtime: true``: block k leaves at ``t0 + k * block_period - lead_s``, i.e. the
  generator runs ``lead_s`` ahead of the wall clock, so the feedforward's preview window
  and the DAQ's FIFO prefill are always covered (lead >= preview + prefill, README).
- ``realtime: false`` (batch): as fast as the graph goes, but never more than
  ``max_blocks_ahead`` blocks ahead of the last ``measured_position`` block (credit-based
  flow control, so a deep pipeline never overruns a subscriber's QoS history).
"""

from __future__ import annotations

import math
import time

import numpy as np
from piezo_waveform.ros_glue import DiagnosticsReporter, declare_parameters, run_node, waveform_msg, waveform_qos
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node

from piezo_feedforward.trajectories import make_trajectory
from piezo_msgs.msg import Waveform

TRAJECTORY_KINDS = ("triangle", "sine", "multisine", "chirp", "file")

PARAMETERS = {
    "sample_rate_hz": (63000.0, "Sample rate of the shared sample clock [Hz]", (1.0e3, 1.0e7)),
    "block_size": (1024, "Samples per published block", (16, 1 << 20)),
    "trajectory": ("triangle", "Waveform: triangle (filtered, first `harmonics` odd harmonics), sine, multisine, "
                   "chirp or file"),
    "frequency_hz": (10.0, "Fundamental frequency of triangle and sine [Hz]", (1.0e-3, 1.0e6)),
    "amplitude_um": (2.0, "Peak amplitude about the offset [um]", (0.0, 1.0e3)),
    "offset_um": (0.0, "Offset of the waveform [um]", (-1.0e3, 1.0e3)),
    "harmonics": (3, "Odd harmonics kept in the filtered triangle (paper: 3)", (1, 1000)),
    "f_min_hz": (10.0, "Lowest line of the multisine / start of the chirp [Hz]", (1.0e-3, 1.0e6)),
    "f_max_hz": (5000.0, "Highest line of the multisine / end of the chirp [Hz]", (1.0e-3, 1.0e6)),
    "n_lines": (200, "Number of multisine lines", (1, 100000)),
    "period_s": (0.5, "Period of the multisine / duration of one chirp sweep [s]", (1.0e-4, 1.0e4)),
    "seed": (0, "Seed of the multisine phases", (0, 2**31 - 1)),
    "waveform_file": ("", "CSV or .npy file played periodically (trajectory: file)"),
    "duration_s": (0.0, "Stop after this much signal [s], rounded up to whole blocks; 0 streams for ever",
                   (0.0, 1.0e7)),
    "start_sample": (0, "Sample index of the first block; -1 derives it from the wall clock", (-1, 2**62)),
    "realtime": (False, "Pace blocks by the wall clock (true) or run as fast as the graph allows (false)"),
    "lead_s": (0.25, "Real-time mode: how far ahead of the wall clock blocks are published [s]", (0.0, 60.0)),
    "max_blocks_ahead": (512, "Batch mode: blocks in flight ahead of the last measured_position block, "
                         "preview included (0: no flow control); half the QoS depth (1000) leaves a slow reader room",
                         (0, 1 << 20)),
    "wait_for_subscribers": (1, "Do not start before desired_position has this many subscribers", (0, 100)),
    "wait_for_topics": (["amplifier_input"], "Do not start before each of these topics has a subscriber, or N "
                        "with 'topic:N' (the chain downstream is up; a DAQ driver subscribes amplifier_input)"),
    "transition_s": (0.01, "Cross-fade time when the trajectory is changed at run time [s]", (0.0, 10.0)),
    "frame_id": ("", "Axis name put in each header's frame_id"),
}

TRAJECTORY_PARAMS = ("trajectory", "frequency_hz", "amplitude_um", "offset_um", "harmonics", "f_min_hz", "f_max_hz",
                     "n_lines", "period_s", "seed", "waveform_file")


def build_trajectory(p: dict):
    """The trajectory object the parameters describe (raises ValueError with a reason)."""
    kind = p["trajectory"]
    fs = p["sample_rate_hz"]
    if kind == "triangle":
        return make_trajectory("triangle", frequency_hz=p["frequency_hz"], amplitude_um=p["amplitude_um"],
                               offset_um=p["offset_um"], harmonics=p["harmonics"], sample_rate_hz=fs)
    if kind == "sine":
        return make_trajectory("sine", frequency_hz=p["frequency_hz"], amplitude_um=p["amplitude_um"],
                               offset_um=p["offset_um"], sample_rate_hz=fs)
    if kind == "multisine":
        return make_trajectory("multisine", f_min_hz=p["f_min_hz"], f_max_hz=p["f_max_hz"], n_lines=p["n_lines"],
                               amplitude_um=p["amplitude_um"], offset_um=p["offset_um"],
                               period_samples=int(round(p["period_s"] * fs)), seed=p["seed"], sample_rate_hz=fs)
    if kind == "chirp":
        return make_trajectory("chirp", f0_hz=p["f_min_hz"], f1_hz=p["f_max_hz"], duration_s=p["period_s"],
                               amplitude_um=p["amplitude_um"], offset_um=p["offset_um"], sample_rate_hz=fs)
    if kind == "file":
        return make_trajectory("file", path=p["waveform_file"], sample_rate_hz=fs, offset_um=p["offset_um"])
    raise ValueError(f"trajectory must be one of {TRAJECTORY_KINDS}, got {kind!r}")


def parse_topic_counts(entries) -> list[tuple[str, int]]:
    """``wait_for_topics`` entries ``'topic'`` or ``'topic:N'`` -> ``[(topic, N)]`` (N >= 1; empty entries skipped).

    The count matters when readers outside the chain (a recorder, a test probe) subscribe a
    topic before the node that really consumes it is active.
    """
    out = []
    for entry in entries:
        text = str(entry).strip()
        topic, sep, count = text.rpartition(":")
        if not sep:
            topic = text
        if not topic:
            continue
        n = 1
        if sep:
            try:
                n = int(count)
            except ValueError:
                raise ValueError(f"wait_for_topics entry {entry!r}: expected 'topic' or 'topic:N'") from None
            if n < 1:
                raise ValueError(f"wait_for_topics entry {entry!r}: N must be >= 1")
        out.append((topic, n))
    return out


class TrajectoryGenerator(Node):
    """Publishes contiguous ``desired_position`` blocks [um]."""

    def __init__(self):
        super().__init__("trajectory_generator")
        self.p = declare_parameters(self, PARAMETERS)
        self.trajectory = build_trajectory(self.p)  # refuse bad parameters before anything runs
        self.wait_topics = parse_topic_counts(self.p["wait_for_topics"])
        self.fs = self.p["sample_rate_hz"]
        self.block = self.p["block_size"]
        self.pub = self.create_publisher(Waveform, "desired_position", waveform_qos())
        self.diag = DiagnosticsReporter(self, "trajectory_generator")
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._old_trajectory = None
        self._fade_start = 0
        # Whole blocks only: downstream filters emit whole segments, so a short last block
        # would wait for samples that never come.
        self.total_samples = (-(-int(round(self.p["duration_s"] * self.fs)) // self.block) * self.block
                              if self.p["duration_s"] > 0 else None)
        start = self.p["start_sample"]
        if start < 0:  # a restart resumes on the clock, downstream sees a gap rather than a rewind
            start = int(time.time() * self.fs) // self.block * self.block
        self.first_sample = start
        self.next_sample = start
        self.blocks_sent = 0
        self.last_measured_end = None
        self.started = False
        self.done = False
        self.t0 = None
        if not self.p["realtime"] and self.p["max_blocks_ahead"] > 0:
            self.create_subscription(Waveform, "measured_position", self._on_measured, waveform_qos())
        # Real time: two ticks per block period. Batch: the measured stream drives the
        # pace (_on_measured); the timer only starts the stream and tops it up.
        period = self.block / self.fs / 2 if self.p["realtime"] else 0.01
        self.timer = self.create_timer(period, self._tick)
        self.get_logger().info(
            f"{self.p['trajectory']} at {self.p['frequency_hz']} Hz, +-{self.p['amplitude_um']} um, "
            f"{self.fs:.0f} S/s in blocks of {self.block}, {'real time' if self.p['realtime'] else 'batch'}")

    # ---------------------------------------------------------------- parameters
    def _on_set_parameters(self, params) -> SetParametersResult:
        changed = {p.name: p.value for p in params}
        fixed = {"sample_rate_hz", "block_size", "realtime", "start_sample"} & set(changed)
        if fixed:
            return SetParametersResult(successful=False, reason=f"{sorted(fixed)} cannot change while streaming")
        if "wait_for_topics" in changed:
            try:
                self.wait_topics = parse_topic_counts(changed["wait_for_topics"])
            except ValueError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        if set(changed) & set(TRAJECTORY_PARAMS):
            trial = dict(self.p)
            trial.update(changed)
            try:
                new = build_trajectory(trial)
            except (ValueError, OSError) as exc:
                return SetParametersResult(successful=False, reason=str(exc))
            # Takes effect at the next block boundary, cross-faded (raised cosine) so the
            # desired position never steps.
            self._old_trajectory, self.trajectory = self.trajectory, new
            self._fade_start = self.next_sample
            self.get_logger().info(f"trajectory changed at sample {self.next_sample}: {changed}")
        self.p.update(changed)
        return SetParametersResult(successful=True)

    def _samples(self, n0: int, n: int) -> np.ndarray:
        y = self.trajectory.samples(n0, n)
        if self._old_trajectory is not None:
            fade_len = max(1, int(round(self.p["transition_s"] * self.fs)))
            k = np.arange(n0, n0 + n) - self._fade_start
            w = np.clip((k + 1) / fade_len, 0.0, 1.0)
            w = 0.5 - 0.5 * np.cos(np.pi * w)
            y = w * y + (1 - w) * self._old_trajectory.samples(n0, n)
            if k[-1] + 1 >= fade_len:
                self._old_trajectory = None
        return y

    # ------------------------------------------------------------------ stream
    def _on_measured(self, msg: Waveform) -> None:
        # Batch flow control is event driven: each measured block frees credit for one more.
        self.last_measured_end = msg.first_sample + len(msg.samples)
        self._tick()

    def _ready(self) -> bool:
        if self.started:
            return True
        if self.pub.get_subscription_count() < self.p["wait_for_subscribers"]:
            return False
        if any(self.count_subscribers(t) < n for t, n in self.wait_topics):
            return False
        if self.t0 is None:  # matched: give the other side's discovery a moment to complete
            self.t0 = time.monotonic() + 0.3
        if time.monotonic() < self.t0:
            return False
        self.started = True
        self.t0 = time.monotonic()
        self.get_logger().info(f"streaming from sample {self.next_sample}")
        return True

    def _due_blocks(self) -> int:
        if self.p["realtime"]:
            elapsed = time.monotonic() - self.t0 + self.p["lead_s"]
            due = int(math.floor(elapsed * self.fs / self.block)) + 1
            return max(0, due - self.blocks_sent)
        if self.p["max_blocks_ahead"] > 0:
            done = self.first_sample if self.last_measured_end is None else self.last_measured_end
            ahead = (self.next_sample - done) // self.block
            return max(0, self.p["max_blocks_ahead"] - ahead)
        return 8

    def _tick(self) -> None:
        if self.done or not self._ready():
            return
        for _ in range(self._due_blocks()):
            n = self.block
            if self.total_samples is not None:
                n = min(n, self.first_sample + self.total_samples - self.next_sample)
                if n <= 0:
                    self.done = True
                    self.timer.cancel()
                    self.get_logger().info(f"done: {self.blocks_sent} blocks, {self.next_sample - self.first_sample} "
                                           "samples")
                    return
            y = self._samples(self.next_sample, n)
            self.pub.publish(waveform_msg(self.next_sample, y, self.fs, "position", "um",
                                          stamp=self.get_clock().now().to_msg(), frame_id=self.p["frame_id"]))
            self.next_sample += n
            self.blocks_sent += 1
        self.diag.set_value("blocks_sent", self.blocks_sent)
        self.diag.set_value("next_sample", self.next_sample)
        self.diag.publish()


def main(args=None) -> int:
    return run_node(TrajectoryGenerator, "trajectory_generator", args)


if __name__ == "__main__":
    raise SystemExit(main())
