"""The messages of the block stream: drive_limits built from the hardware side's limits; the progress log's QoS."""

from __future__ import annotations

import math
import time
from types import SimpleNamespace

import pytest
from builtin_interfaces.msg import Time
from piezo_waveform.ros_topics import PROGRESS_LOG_DEPTH, drive_limits_msg, progress_log_qos
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from piezo_msgs.msg import LearningState


def _limits(input_range_v: float, drive_quantity: str = "charge", drive_unit: str = "C"):
    amplifier = SimpleNamespace(output_voltage_limit_v=200.0, output_current_limit_a=0.1, load_capacitance_f=15e-9)
    return SimpleNamespace(drive_quantity=drive_quantity, drive_unit=drive_unit, gain=4.5e-7, amplifier=amplifier,
                           input_range_v=input_range_v)


@pytest.mark.parametrize(("input_range_v", "sent"), [(10.0, 10.0), (math.inf, 0.0)], ids=["DAQ range", "none"])
def test_drive_limits_carry_every_limit_and_an_infinite_input_range_as_none(input_range_v, sent):
    msg = drive_limits_msg(_limits(input_range_v), Time(sec=12, nanosec=34))
    assert (msg.drive_quantity, msg.drive_unit, msg.gain) == ("charge", "C", 4.5e-7)
    assert (msg.output_voltage_limit_v, msg.output_current_limit_a, msg.load_capacitance_f) == (200.0, 0.1, 15e-9)
    assert msg.input_range_v == sent
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (12, 34)


def test_drive_limits_without_a_stamp_leave_the_header_zero():
    msg = drive_limits_msg(_limits(5.0, "voltage", "V"))
    assert (msg.drive_quantity, msg.drive_unit, msg.input_range_v) == ("voltage", "V", 5.0)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (0, 0)


def test_a_progress_log_reaches_a_reader_matched_after_it_was_published_whole_up_to_its_depth(context):
    # The failure this guards: a batch ILC run learned in 0.5 s, before the experiment's probe had
    # matched the feedforward's learning_state writer (discovery on a loaded host), and waited 216 s.
    sent = PROGRESS_LOG_DEPTH + 44
    writer = Node("progress_writer", context=context)
    pub = writer.create_publisher(LearningState, "learning_state", progress_log_qos())
    for k in range(sent):
        pub.publish(LearningState(state="learning", iteration=k))
    reader = Node("progress_reader", context=context)
    got = []
    reader.create_subscription(LearningState, "learning_state", lambda m: got.append(m.iteration), progress_log_qos())
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(reader)
    deadline = time.monotonic() + 30.0
    while len(got) < PROGRESS_LOG_DEPTH and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.1)
    executor.shutdown()
    writer.destroy_node()
    reader.destroy_node()
    assert got == list(range(sent - PROGRESS_LOG_DEPTH, sent))
