"""The messages of the block stream: drive_limits built from the hardware side's limits."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest
from builtin_interfaces.msg import Time
from piezo_waveform.ros_topics import drive_limits_msg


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
