"""Streaming-signal contract of ``piezo_msgs/Waveform``, shared by every node.

Pure Python (numpy/scipy, no rclpy): a DAQ driver that replaces the amplifier and
simulator uses the same checks as the emulators do. ``ros_glue`` is the thin rclpy side.
"""

from piezo_waveform.sequencer import BlockSequencer, BlockVerdict

__all__ = ["BlockFilter", "BlockSequencer", "BlockVerdict"]


def __getattr__(name):
    # BlockFilter pulls in scipy.signal (~0.5 s); only the nodes that filter pay for it.
    if name == "BlockFilter":
        from piezo_waveform.filters import BlockFilter

        return BlockFilter
    raise AttributeError(name)
