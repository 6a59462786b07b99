"""``recorder``: writes rosbag2 bags (MCAP by default, or sqlite3) of the topics you name.

Messages are stored exactly as they travel (serialized CDR from a raw subscription), so
``ros2 bag info`` / ``ros2 bag play`` read the bag on a real ROS 2 install, and
:func:`piezo_bringup.bagio.load_waveforms` turns it back into arrays. The subscriptions
use the waveform QoS (reliable, deep history), so every published block is in the bag, unless the
recorder falls more than that history behind (then the loss is reported, below).

It never locks data away:

- every ``chunk_s`` (1 s) what was written is made crash-proof: the MCAP chunk is closed and the
  file flushed, the sqlite3 transaction committed. A SIGKILL or a power cut loses at most that
  last second; ``load_waveforms`` reads such a bag, and ``recorder --reindex BAG`` repairs it;
- a storage error (a full disk: ENOSPC) is an ERROR on ``/diagnostics``; the recorder stops
  recording, keeps what was written readable, and exits with status 4;
- Ctrl-C (or SIGTERM) drains what is still coming, closes the bag, and prints how many messages
  per topic were written;
- a block that never reached it is reported, never silently missing: each Waveform topic's
  ``first_sample`` indices are checked as they arrive, and a hole (a recorder that fell more than
  the QoS depth behind a fast batch graph, blocks lost on the way) is an ERROR ``samples_lost``
  on ``/diagnostics`` naming the topic and the samples, and is counted in the closing summary.

Exit status: 0 closed cleanly; 2 invalid parameters or the bag cannot be created; 4 a storage
error stopped the recording (what was written is kept; ``--reindex`` completes the bag).
``recorder --reindex BAG`` exits 0 when it recovered messages, 1 when there was nothing to recover.
"""

from __future__ import annotations

import errno
import functools
import importlib
import signal
import struct
import sys
import threading
import time
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from piezo_model.parameters import RECORDER
from piezo_waveform import ERROR
from piezo_waveform.ros_glue import (
    PROGRESS_LOG_DEPTH,
    WAVEFORM_QOS_DEPTH,
    DiagnosticsReporter,
    declare_parameters,
    latched_qos,
    progress_log_qos,
    subscribe_waveform,
)
from piezo_waveform.sequencer import MAX_SAMPLE_INDEX, BlockSequencer
from rclpy.node import Node
from rclpy.utilities import remove_ros_args

from piezo_bringup.bagio import BagError, BagWriter, reindex
from piezo_msgs.msg import DriveLimits, LearningState, TrackingReport, TrajectoryInfo, Waveform

KNOWN_TYPES = {
    "desired_position": "piezo_msgs/msg/Waveform",
    "amplifier_input": "piezo_msgs/msg/Waveform",
    "drive": "piezo_msgs/msg/Waveform",
    "measured_position": "piezo_msgs/msg/Waveform",
    # tube_sim's ground truth and probe_sim's height (a raster scan's streams).
    "true_position": "piezo_msgs/msg/Waveform",
    "topography": "piezo_msgs/msg/Waveform",
    "tracking": "piezo_msgs/msg/TrackingReport",
    "trajectory": "piezo_msgs/msg/TrajectoryInfo",
    "drive_limits": "piezo_msgs/msg/DriveLimits",
    "learning_state": "piezo_msgs/msg/LearningState",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
}
CLASSES = {"piezo_msgs/msg/Waveform": Waveform, "piezo_msgs/msg/TrackingReport": TrackingReport,
           "piezo_msgs/msg/TrajectoryInfo": TrajectoryInfo, "piezo_msgs/msg/DriveLimits": DriveLimits,
           "piezo_msgs/msg/LearningState": LearningState, "diagnostic_msgs/msg/DiagnosticArray": DiagnosticArray}
LATCHED = {"piezo_msgs/msg/TrajectoryInfo", "piezo_msgs/msg/DriveLimits"}
#: Logs kept for late joiners (a recorder matched late still records every iteration).
PROGRESS_LOGS = {"piezo_msgs/msg/LearningState"}
#: The QoS the graph's publishers offer, recorded per topic as `ros2 bag record` does: `ros2 bag play`
#: offers it again, and a latched topic replayed as volatile would not reach a transient-local reader.
OFFERED_QOS = {"piezo_msgs/msg/Waveform": f"reliable,keep_last:{WAVEFORM_QOS_DEPTH}",
               "piezo_msgs/msg/TrajectoryInfo": "reliable,keep_last:1,transient_local",
               "piezo_msgs/msg/DriveLimits": "reliable,keep_last:1,transient_local",
               "piezo_msgs/msg/TrackingReport": "reliable,keep_last:100",
               "piezo_msgs/msg/LearningState": f"reliable,keep_last:{PROGRESS_LOG_DEPTH},transient_local",
               "diagnostic_msgs/msg/DiagnosticArray": "reliable,keep_last:100"}


def waveform_extent(raw) -> tuple[int, int, float]:
    """``(first_sample, number of samples, sample_rate)`` of a serialized Waveform (little-endian CDR).

    Read from the header fields without deserializing the samples: the recorder checks every block.
    """
    body = memoryview(raw)[4:]                      # after the encapsulation header
    off = 8                                         # header.stamp: int32 sec, uint32 nanosec
    off += 4 + struct.unpack_from("<I", body, off)[0]   # header.frame_id
    off = (off + 7) & ~7
    first, rate = struct.unpack_from("<Qd", body, off)
    off += 16
    for _ in range(2):                              # quantity, unit
        off = (off + 3) & ~3
        off += 4 + struct.unpack_from("<I", body, off)[0]
    off = (off + 3) & ~3
    return int(first), int(struct.unpack_from("<I", body, off)[0]), float(rate)


def message_class(msgtype: str):
    """``pkg/msg/Name`` to the generated Python class."""
    pkg, _, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


class Recorder(Node):
    """Records raw (serialized) messages into a rosbag2 bag."""

    def __init__(self):
        super().__init__("recorder")
        self.params = declare_parameters(self, RECORDER)
        self.diag = DiagnosticsReporter(self, "recorder")
        out = self.params["output"] or time.strftime("piezo_%Y%m%d_%H%M%S")
        self.path = Path(out).expanduser().resolve()
        self.writer = BagWriter(self.path, storage=self.params["storage"])
        self.writer.open()
        self.failed: OSError | None = None
        self.sequencers: dict[str, BlockSequencer] = {}   # per Waveform topic: holes are reported
        self.written = 0
        self.subs = []
        for topic in self.params["topics"]:
            name = self.resolve_topic_name(topic)
            msgtype = KNOWN_TYPES.get(topic) or KNOWN_TYPES.get(name.rsplit("/", 1)[-1])
            if msgtype is None:
                raise ValueError(f"topic {topic!r}: unknown message type (known: {sorted(KNOWN_TYPES)})")
            cls = CLASSES.get(msgtype) or message_class(msgtype)
            self.writer.add_topic(name, msgtype, OFFERED_QOS.get(msgtype))
            callback = functools.partial(self._on_raw, name)
            if msgtype == "piezo_msgs/msg/Waveform":
                self.subs.append(subscribe_waveform(self, name, callback, self.diag, msg_type=cls, raw=True))
                self.sequencers[name] = BlockSequencer(max_block_samples=MAX_SAMPLE_INDEX)
            else:
                qos = latched_qos() if msgtype in LATCHED else progress_log_qos() if msgtype in PROGRESS_LOGS else 100
                self.subs.append(self.create_subscription(cls, name, callback, qos, raw=True))
        self._guarded(self.writer.flush)   # sqlite3: the topics are committed before the first message
        self.flush_timer = self.create_timer(self.params["chunk_s"], lambda: self._guarded(self.writer.flush))
        self.get_logger().info(f"recording {len(self.params['topics'])} topics to {self.path} "
                               f"({self.params['storage']}, on disk every {self.params['chunk_s']:g} s)")

    def _guarded(self, action, *args) -> None:
        if self.failed is not None:
            return
        try:
            action(*args)
        except OSError as exc:
            self._storage_failed(exc)

    def _on_raw(self, topic: str, data: bytes) -> None:
        self._guarded(self.writer.write_raw, topic, data, self.get_clock().now().nanoseconds)
        if self.failed is not None:
            return
        self.written += 1
        self.diag.set_value("messages_written", self.written)   # on disk within chunk_s
        seq = self.sequencers.get(topic)
        if seq is not None:
            try:
                verdict = seq.check(*waveform_extent(data))
            except struct.error:
                return
            if verdict.kind == "gap":
                self.diag.event("samples_lost", f"{topic}: {verdict.detail}, not in the bag "
                                f"({seq.samples_missing} samples of this topic so far)", ERROR, verdict.missing)

    def samples_lost(self) -> dict[str, int]:
        """Samples of each Waveform topic that never reached the recorder (holes between its blocks)."""
        return {t: s.samples_missing for t, s in self.sequencers.items() if s.samples_missing}

    def _storage_failed(self, exc: OSError) -> None:
        # Stop writing at once: a full disk stays full, and every further write would only cut the
        # file's last complete chunk shorter. What is on disk stays readable.
        self.failed = exc
        kind = "disk_full" if exc.errno == errno.ENOSPC else "storage_error"
        total = sum(self.writer.counts.values())
        self.diag.event(kind, f"{exc.strerror or exc} writing {self.path}: recording stopped after {total} "
                        "messages; what reached the disk is kept readable (recorder --reindex BAG completes the bag)",
                        ERROR)
        for sub in self.subs:
            self.destroy_subscription(sub)
        self.subs.clear()
        self.writer.abort()

    def close(self) -> dict:
        if self.failed is None:
            try:
                self.writer.close()
            except OSError as exc:
                self._storage_failed(exc)
        return dict(self.writer.counts)


DRAIN_IDLE_S = 0.5   # on Ctrl-C: stop draining after this long without a message ...
DRAIN_MAX_S = 4.0    # ... or after this long (a live graph never goes idle), > one heartbeat period


EXIT_INVALID = 2
EXIT_STORAGE_FAILED = 4


def reindex_main(bags) -> int:
    """``recorder --reindex BAG [BAG ...]``: complete bags whose recorder could not close them."""
    status = 0
    for bag in bags:
        try:
            report = reindex(bag)
        except (BagError, OSError) as exc:
            print(f"recorder: --reindex {bag}: {exc}", file=sys.stderr, flush=True)
            status = 1
            continue
        counts = ", ".join(f"{t}: {c}" for t, c in sorted(report["counts"].items()))
        tail = "" if report["complete_input"] else f"; a cut-short tail of {report['dropped_tail_bytes']} bytes dropped"
        print(f"recorder: reindexed {report['bag']} ({counts}){tail}; the original is kept as {report['original']}",
              flush=True)
    return status


def main(args=None) -> int:
    argv = remove_ros_args(sys.argv if args is None else ["recorder", *args])[1:]
    if argv and argv[0] == "--reindex":
        if len(argv) < 2:
            print("usage: recorder --reindex BAG [BAG ...]", file=sys.stderr)
            return EXIT_INVALID
        return reindex_main(argv[1:])
    # Our own SIGINT/SIGTERM handling: on Ctrl-C keep spinning until what the subscriptions
    # already hold is written, then close the bag (rclpy's handler would stop at once).
    rclpy.init(args=args, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    node = None
    status = 0
    try:
        node = Recorder()
        executor = rclpy.executors.SingleThreadedExecutor()
        executor.add_node(node)
        while not stop.is_set() and node.failed is None:
            executor.spin_once(timeout_sec=0.1)
        if node.failed is not None:
            # Let /diagnostics carry the ERROR out before the process ends.
            end = time.monotonic() + 0.5
            while time.monotonic() < end:
                executor.spin_once(timeout_sec=0.05)
        else:
            _drain(node, executor)
    except (ValueError, OSError, rclpy.exceptions.ParameterException) as exc:
        print(f"recorder: {exc}", file=sys.stderr, flush=True)
        status = EXIT_INVALID
    finally:
        if node is not None:
            counts = node.close()
            summary = ", ".join(f"{t}: {c}" for t, c in sorted(counts.items()))
            if node.failed is not None:
                print(f"recorder: recording stopped: {node.failed.strerror or node.failed} ({node.path}) after "
                      f"{summary}; what reached the disk (all but the last chunk_s) is readable; complete the bag "
                      f"with `recorder --reindex {node.path}`", file=sys.stderr, flush=True)
                status = EXIT_STORAGE_FAILED
            else:
                print(f"recorder: closed {node.path} ({summary})", flush=True)
            lost = node.samples_lost()
            if lost:
                print("recorder: samples that never reached the recorder, not in the bag: "
                      + ", ".join(f"{t}: {n}" for t, n in sorted(lost.items())), file=sys.stderr, flush=True)
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return status


def _drain(node: Recorder, executor) -> None:
    # Keep taking messages until none has come for DRAIN_IDLE_S, or DRAIN_MAX_S. A reader that
    # was behind (busy, stopped) also has blocks still to come from the writers' histories: the
    # reliable protocol resends what the transport dropped only on the writer's next heartbeat
    # (Fast DDS: every 3 s), so "nothing ready right now" does not mean "nothing published before
    # the stop is missing".
    deadline = time.monotonic() + DRAIN_MAX_S
    last, last_change = sum(node.writer.counts.values()), time.monotonic()
    while time.monotonic() < deadline and time.monotonic() - last_change < DRAIN_IDLE_S and node.failed is None:
        executor.spin_once(timeout_sec=0.02)
        total = sum(node.writer.counts.values())
        if total != last:
            last, last_change = total, time.monotonic()


if __name__ == "__main__":
    raise SystemExit(main())
