"""One import path for the ROS side of the block-stream contract: the names of its five modules.

These six are the only modules of ``piezo_waveform`` that import rclpy; the rest is pure:

- :mod:`~piezo_waveform.ros_topics`: waveform messages and QoS (:func:`waveform_qos`,
  :func:`waveform_msg`, :func:`samples_of`, :func:`subscribe_waveform`, :func:`latched_qos`,
  :func:`progress_log_qos`, :func:`drive_limits_msg`);
- :mod:`~piezo_waveform.ros_parameters`: :func:`declare_parameters` and :class:`ParameterHandler`;
- :mod:`~piezo_waveform.ros_diagnostics`: :class:`DiagnosticsReporter`;
- :mod:`~piezo_waveform.ros_lifecycle`: :class:`ManagedWaveformNode`;
- :mod:`~piezo_waveform.ros_main`: :func:`run_node` and the check for a second graph.

A DAQ driver that replaces the emulators builds on the same pieces: :func:`waveform_qos`,
:func:`waveform_msg`, :class:`~piezo_waveform.intake.BlockIntake` (with
:meth:`DiagnosticsReporter.event` as its report), :class:`ManagedWaveformNode` and :func:`run_node`.
"""

from __future__ import annotations

from piezo_waveform.matched import MatchedPublisher
from piezo_waveform.ros_diagnostics import DiagnosticsReporter
from piezo_waveform.ros_lifecycle import ManagedWaveformNode
from piezo_waveform.ros_main import NAMESPACE_CHECKED_ENV, DuplicateNodeError, find_running, run_node
from piezo_waveform.ros_parameters import ParameterHandler, declare_parameters, parameter_descriptor
from piezo_waveform.ros_topics import (
    PROGRESS_LOG_DEPTH,
    WAVEFORM_QOS_DEPTH,
    drive_limits_msg,
    latched_qos,
    matched_publisher,
    progress_log_qos,
    samples_of,
    subscribe_waveform,
    waveform_msg,
    waveform_qos,
)

__all__ = [
    "NAMESPACE_CHECKED_ENV", "PROGRESS_LOG_DEPTH", "WAVEFORM_QOS_DEPTH", "DiagnosticsReporter", "DuplicateNodeError",
    "ManagedWaveformNode", "MatchedPublisher", "ParameterHandler", "declare_parameters", "drive_limits_msg",
    "find_running", "latched_qos", "matched_publisher", "parameter_descriptor", "progress_log_qos", "run_node",
    "samples_of", "subscribe_waveform", "waveform_msg", "waveform_qos",
]
