"""The messages of the block stream and the QoS of the topics that carry them: build, read, subscribe.

Every waveform topic (``desired_position``, ``amplifier_input``, ``drive``, ``measured_position``)
uses :func:`waveform_qos`; a description a late joiner must still get (``trajectory``,
``drive_limits``) uses :func:`latched_qos`.
"""

from __future__ import annotations

import array
import math

import numpy as np
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from piezo_msgs.msg import DriveLimits, Waveform
from piezo_waveform.intake import ERROR, WARN
from piezo_waveform.matched import MatchedPublisher

__all__ = ["PROGRESS_LOG_DEPTH", "WAVEFORM_QOS_DEPTH", "drive_limits_msg", "latched_qos", "matched_publisher",
           "progress_log_qos", "samples_of", "subscribe_waveform", "waveform_msg", "waveform_qos"]

# Reliable, volatile, deep history: a subscriber that falls behind for a few seconds
# (start-up, a GC pause, a busy core) still receives every block, and a node that
# restarts does not get stale history replayed at it.
WAVEFORM_QOS_DEPTH = 1000


def waveform_qos(depth: int = WAVEFORM_QOS_DEPTH) -> QoSProfile:
    """QoS of every waveform topic (desired_position, amplifier_input, drive, measured_position)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(depth),
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


def subscribe_waveform(node, topic: str, callback, diag=None, msg_type=Waveform, raw: bool = False):
    """A waveform subscription (waveform QoS) whose lost messages are reported to ``diag``.

    Blocks lost on the way are seen twice: the sequencer reports the index gap they leave (every
    consumer's :class:`~piezo_waveform.intake.BlockIntake`), and the middleware's message-lost
    status, where the RMW gives it (Fast DDS: samples it knows it lost), is counted here as
    ``messages_lost`` (ERROR) on ``/diagnostics``.
    """
    events = None
    if diag is not None:
        seen = [0]

        def on_lost(info) -> None:
            new = int(info.total_count) - seen[0]
            seen[0] = int(info.total_count)
            if new > 0:
                diag.event("messages_lost", f"{new} messages on {topic} lost before this node read them "
                           f"({info.total_count} so far)", ERROR, new)

        events = SubscriptionEventCallbacks(message_lost=on_lost)
    return node.create_subscription(msg_type, topic, callback, waveform_qos(), event_callbacks=events, raw=raw)


def latched_qos() -> QoSProfile:
    """QoS of a description a late joiner must still get (trajectory, drive_limits): the last one, kept."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


#: Messages of a progress log (``learning_state``) its publisher keeps for late joiners.
PROGRESS_LOG_DEPTH = 256


def progress_log_qos() -> QoSProfile:
    """QoS of a progress log a late joiner must still get whole (``learning_state``: one message an iteration).

    Transient local: a reader whose match with the publisher comes late (discovery on a loaded
    host can take seconds) still gets every state since the start, up to :data:`PROGRESS_LOG_DEPTH`.
    """
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=PROGRESS_LOG_DEPTH,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def waveform_msg(first_sample: int, samples: np.ndarray, sample_rate: float, quantity: str, unit: str,
                 stamp=None, frame_id: str = "") -> Waveform:
    """Build a Waveform; the float64 array is copied in one memcpy, never through a list."""
    msg = Waveform()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.first_sample = int(first_sample)
    msg.sample_rate = float(sample_rate)
    msg.quantity = quantity
    msg.unit = unit
    buf = array.array("d")
    buf.frombytes(np.ascontiguousarray(samples, dtype=np.float64).tobytes())
    msg.samples = buf
    return msg


def samples_of(msg: Waveform) -> np.ndarray:
    """The samples of a Waveform as a read-only float64 array (zero copy)."""
    return np.frombuffer(msg.samples, dtype=np.float64)


def drive_limits_msg(limits, stamp=None) -> DriveLimits:
    """The ``drive_limits`` message of a ``piezo_model.limits.DriveLimits`` (what the hardware side can put out).

    An input without a range of its own (``input_range_v`` infinite: the emulated amplifier) is
    sent as 0, the message's "none".
    """
    amplifier = limits.amplifier
    msg = DriveLimits(drive_quantity=limits.drive_quantity, drive_unit=limits.drive_unit, gain=limits.gain,
                      output_voltage_limit_v=amplifier.output_voltage_limit_v,
                      output_current_limit_a=amplifier.output_current_limit_a,
                      load_capacitance_f=amplifier.load_capacitance_f,
                      input_range_v=limits.input_range_v if math.isfinite(limits.input_range_v) else 0.0)
    if stamp is not None:
        msg.header.stamp = stamp
    return msg


def matched_publisher(node, publisher, topic: str, min_subscribers: int, diag=None) -> MatchedPublisher:
    """``publisher`` behind a :class:`~piezo_waveform.matched.MatchedPublisher` that says its long holds.

    They go to ``/diagnostics`` as ``held_for_readers`` (WARN) through ``diag``, else to the log.
    """

    def report(text: str) -> None:
        if diag is not None:
            diag.event("held_for_readers", text, WARN)
        else:
            node.get_logger().warning(text)
    return MatchedPublisher(publisher, min_subscribers, topic=topic, report=report)
