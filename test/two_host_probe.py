"""A probe on one host of the two-host rig: prints what it receives, one line each, for the test to read.

``M <first_sample> <n> <wall time>`` per ``measured_position`` block, ``D <json>`` per diagnostic
status of the graph's nodes (name, level, message, values). Runs until SIGINT/SIGTERM.
"""

import json
import signal
import sys
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from piezo_waveform.ros_glue import waveform_qos
from rclpy.signals import SignalHandlerOptions

from piezo_msgs.msg import Waveform


def main() -> int:
    namespace = sys.argv[1] if len(sys.argv) > 1 else "/piezo"
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("two_host_probe")
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(1))

    def on_measured(msg):
        print(f"M {msg.first_sample} {len(msg.samples)} {time.time():.3f}", flush=True)

    def on_diag(msg):
        for s in msg.status:
            print("D " + json.dumps({"name": s.name, "level": int.from_bytes(s.level, "little")
                                     if isinstance(s.level, bytes) else int(s.level), "message": s.message,
                                     "values": {kv.key: kv.value for kv in s.values}, "t": time.time()}),
                  flush=True)

    node.create_subscription(Waveform, f"{namespace}/measured_position", on_measured, waveform_qos())
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 1000)
    print("READY", flush=True)
    while not stop:
        rclpy.spin_once(node, timeout_sec=0.1)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
