"""The recorder's own check of what reached it: a Waveform's extent read from its CDR bytes."""

import numpy as np
import pytest
from piezo_bringup.recorder_node import waveform_extent
from piezo_waveform.ros_glue import waveform_msg
from piezo_waveform.sequencer import MAX_SAMPLE_INDEX, BlockSequencer
from rclpy.serialization import serialize_message


# Every alignment case of the variable-length strings before and after first_sample.
@pytest.mark.parametrize("frame_id", ["", "y", "abc", "abcdefg", "abcdefgh", "scanner/x_axis_1"])
@pytest.mark.parametrize(("quantity", "unit"), [("position", "um"), ("voltage", "V"), ("charge", "C"), ("", "")])
@pytest.mark.parametrize("n", [0, 1, 3, 1024])
def test_extent_is_read_from_the_serialized_message(frame_id, quantity, unit, n):
    first = (1 << 63) - 4096 if n == 1 else 1_000_000_007 * n
    raw = serialize_message(waveform_msg(first, np.arange(n, dtype=float), 63000.0, quantity, unit,
                                         frame_id=frame_id))
    assert waveform_extent(raw) == (first, n, 63000.0)


def test_holes_between_recorded_blocks_are_counted_sample_for_sample():
    seq = BlockSequencer(max_block_samples=MAX_SAMPLE_INDEX)
    kinds = []
    for k in [0, 1, 2, 5, 6, 9]:   # blocks 3, 4, 7 and 8 never arrived
        raw = serialize_message(waveform_msg(k * 1024, np.zeros(1024), 63000.0, "position", "um"))
        kinds.append(seq.check(*waveform_extent(raw)).kind)
    assert kinds == ["first", "ok", "ok", "gap", "ok", "gap"]
    assert seq.samples_missing == 4 * 1024
