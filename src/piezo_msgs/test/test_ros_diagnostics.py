"""DiagnosticsReporter: values provided lazily are read when, and only when, a status goes out."""

from __future__ import annotations

import pytest
import rclpy
from piezo_waveform.ros_diagnostics import DiagnosticsReporter


class _Kept:
    def __init__(self):
        self.arrays = []

    def publish(self, arr) -> None:
        self.arrays.append(arr)


@pytest.fixture
def diag(context):
    node = rclpy.create_node("diag_test", context=context, enable_rosout=False)
    reporter = DiagnosticsReporter(node, "test", period_s=0.0, burst_interval_s=0.0)
    reporter.pub = _Kept()
    try:
        yield reporter
    finally:
        node.destroy_node()


def _values(arr) -> dict:
    return {kv.key: kv.value for kv in arr.status[0].values}


def test_provided_values_are_read_at_each_publish_and_kept_when_left_out(diag):
    state = {"blocks": 0, "calls": 0}

    def provided():
        state["calls"] += 1
        return {"blocks_out": state["blocks"]} if state["blocks"] else {}

    diag.provide(provided)
    diag.set_value("preview_samples", 630)
    assert state["calls"] == 0                # nothing is read until a status goes out
    diag.publish()
    assert "blocks_out" not in _values(diag.pub.arrays[-1])   # absent until the provider gives it
    for n in (5, 17):
        state["blocks"] = n
        diag.publish()
        assert _values(diag.pub.arrays[-1]) == {"blocks_out": str(n), "preview_samples": "630"}
    state["blocks"] = 0                        # the provider leaves the key out: its last value stays
    diag.publish()
    assert _values(diag.pub.arrays[-1])["blocks_out"] == "17"
    assert state["calls"] == len(diag.pub.arrays) == 4


def test_an_event_status_carries_the_provided_values_of_that_moment(diag):
    lead = {"ms": 12.5}
    diag.provide(lambda: {"lead_ms": f"{lead['ms']:.2f}"})
    lead["ms"] = 3.25
    diag.event("underrun", "DAQ FIFO empty", count=2)
    values = _values(diag.pub.arrays[-1])
    assert values["lead_ms"] == "3.25" and values["underrun"] == "2"
    assert values["last_underrun"] == "DAQ FIFO empty"
