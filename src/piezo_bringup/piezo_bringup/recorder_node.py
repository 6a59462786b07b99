"""``recorder``: writes rosbag2 bags (MCAP by default, or sqlite3) of the topics you name.

Messages are stored exactly as they travel (serialized CDR from a raw subscription), so
``ros2 bag info`` / ``ros2 bag play`` read the bag on a real ROS 2 install, and
:func:`piezo_bringup.bagio.load_waveforms` turns it back into arrays. The subscriptions
use the waveform QoS (reliable, deep history), so every published block is in the bag.
Ctrl-C closes the bag cleanly and prints how many messages per topic were written.
"""

from __future__ import annotations

import importlib
import signal
import sys
import threading
import time
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from piezo_model.parameters import RECORDER
from piezo_waveform.ros_glue import declare_parameters, latched_qos, waveform_qos
from rclpy.node import Node

from piezo_bringup.bagio import BagWriter
from piezo_msgs.msg import DriveLimits, LearningState, TrackingReport, TrajectoryInfo, Waveform

KNOWN_TYPES = {
    "desired_position": "piezo_msgs/msg/Waveform",
    "amplifier_input": "piezo_msgs/msg/Waveform",
    "drive": "piezo_msgs/msg/Waveform",
    "measured_position": "piezo_msgs/msg/Waveform",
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


def message_class(msgtype: str):
    """``pkg/msg/Name`` to the generated Python class."""
    pkg, _, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


class Recorder(Node):
    """Records raw (serialized) messages into a rosbag2 bag."""

    def __init__(self):
        super().__init__("recorder")
        self.params = declare_parameters(self, RECORDER)
        if self.params["storage"] not in ("mcap", "sqlite3"):
            raise ValueError(f"storage must be mcap or sqlite3, got {self.params['storage']!r}")
        out = self.params["output"] or time.strftime("piezo_%Y%m%d_%H%M%S")
        self.path = Path(out).expanduser().resolve()
        self.writer = BagWriter(self.path, storage=self.params["storage"])
        self.writer.open()
        for topic in self.params["topics"]:
            name = self.resolve_topic_name(topic)
            msgtype = KNOWN_TYPES.get(topic) or KNOWN_TYPES.get(name.rsplit("/", 1)[-1])
            if msgtype is None:
                raise ValueError(f"topic {topic!r}: unknown message type (known: {sorted(KNOWN_TYPES)})")
            cls = CLASSES.get(msgtype) or message_class(msgtype)
            self.writer.add_topic(name, msgtype)
            if msgtype == "piezo_msgs/msg/Waveform":
                qos = waveform_qos()
            else:
                qos = latched_qos() if msgtype in LATCHED else 100
            self.create_subscription(cls, name, lambda data, n=name: self._on_raw(n, data), qos, raw=True)
        self.get_logger().info(f"recording {len(self.params['topics'])} topics to {self.path} "
                               f"({self.params['storage']})")

    def _on_raw(self, topic: str, data: bytes) -> None:
        self.writer.write_raw(topic, data, self.get_clock().now().nanoseconds)

    def close(self) -> dict:
        self.writer.close()
        return dict(self.writer.counts)


DRAIN_IDLE_S = 0.5   # on Ctrl-C: stop draining after this long without a message ...
DRAIN_MAX_S = 4.0    # ... or after this long (a live graph never goes idle), > one heartbeat period


def main(args=None) -> int:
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
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.1)
        # Drain: keep taking messages until none has come for DRAIN_IDLE_S, or DRAIN_MAX_S.
        # A reader that was behind (busy, stopped) also has blocks still to come from the
        # writers' histories: the reliable protocol resends what the transport dropped only
        # on the writer's next heartbeat (Fast DDS: every 3 s), so "nothing ready right now"
        # does not mean "nothing published before the stop is missing".
        deadline = time.monotonic() + DRAIN_MAX_S
        last, last_change = sum(node.writer.counts.values()), time.monotonic()
        while time.monotonic() < deadline and time.monotonic() - last_change < DRAIN_IDLE_S:
            executor.spin_once(timeout_sec=0.02)
            total = sum(node.writer.counts.values())
            if total != last:
                last, last_change = total, time.monotonic()
    except (ValueError, OSError, rclpy.exceptions.ParameterException) as exc:
        print(f"recorder: {exc}", file=sys.stderr, flush=True)
        status = 2
    finally:
        if node is not None:
            counts = node.close()
            summary = ", ".join(f"{t}: {c}" for t, c in sorted(counts.items()))
            print(f"recorder: closed {node.path} ({summary})", flush=True)
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return status


if __name__ == "__main__":
    raise SystemExit(main())
