"""``relay``: republishes every Waveform from ``input`` to ``output`` unchanged.

A chain of relays with the same message type and hop count as the positioning graph
measures the transport's own limit (``make bench`` compares the two side by side).
"""

from __future__ import annotations

from piezo_model.parameters import RELAY
from piezo_waveform.ros_glue import declare_parameters, matched_publisher, run_node, waveform_qos
from rclpy.node import Node

from piezo_msgs.msg import Waveform


class Relay(Node):
    """input -> output, nothing else."""

    def __init__(self):
        super().__init__("relay")
        self.params = declare_parameters(self, RELAY)
        self.pub = matched_publisher(self, self.create_publisher(Waveform, "output", waveform_qos()), "output",
                                     self.params["wait_for_subscribers"])
        self.create_timer(0.05, self.pub.flush)
        self.create_subscription(Waveform, "input", self.on_input if self.params["stamp_output"] else self.pub.publish,
                                 waveform_qos())

    def on_input(self, msg: Waveform) -> None:
        msg.header.stamp = self.get_clock().now().to_msg()
        self.pub.publish(msg)


def main(args=None) -> int:
    return run_node(Relay, "relay", args)


if __name__ == "__main__":
    raise SystemExit(main())
