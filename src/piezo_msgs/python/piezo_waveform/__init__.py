"""Streaming-signal contract of ``piezo_msgs/Waveform``, shared by every node.

Pure Python (numpy/scipy, no rclpy): a DAQ driver that replaces the amplifier and
simulator uses the same checks as the emulators do.
"""

from piezo_waveform.filters import BlockFilter
from piezo_waveform.sequencer import BlockSequencer, BlockVerdict

__all__ = ["BlockFilter", "BlockSequencer", "BlockVerdict"]
