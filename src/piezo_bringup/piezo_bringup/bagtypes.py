"""The bags' message types and QoS: a typestore that knows piezo_msgs, QoS specs as rosbag2 records them.

Pure Python on top of :mod:`rosbags` (no rclpy); :mod:`piezo_bringup.bagwriter` writes with them and
:mod:`piezo_bringup.bagio` reads with them.
"""

from __future__ import annotations

import os
from pathlib import Path

from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

__all__ = ["DEFAULT_QOS_SPEC", "PIEZO_MESSAGES", "TRACKING_REPORT_MSGTYPE", "WAVEFORM_MSG", "WAVEFORM_MSGTYPE",
           "qos_from_spec", "waveform_typestore"]

WAVEFORM_MSGTYPE = "piezo_msgs/msg/Waveform"
TRACKING_REPORT_MSGTYPE = "piezo_msgs/msg/TrackingReport"
#: The other piezo_msgs messages a bag may hold (their .msg files are registered when found).
PIEZO_MESSAGES = ("TrackingReport", "TrajectoryInfo", "DriveLimits", "LearningState")

#: Fallback definition, used only when ``piezo_msgs/msg/Waveform.msg`` cannot be found.
WAVEFORM_MSG = """\
std_msgs/Header header      # stamp = time of the first sample
uint64 first_sample         # index of samples[0] on the shared sample clock
float64 sample_rate         # Hz
string quantity             # position, voltage, charge
string unit                 # um, V, C
float64[] samples
"""

#: Default offered QoS: the recorder must not lose blocks, so reliable and keep-all.
DEFAULT_QOS_SPEC = "reliable,keep_all"


def _msg_candidates(name: str) -> list[Path]:
    """Locations of ``piezo_msgs/msg/<name>.msg``: installed share dirs first, then the source tree."""
    paths = [
        Path(prefix) / "share" / "piezo_msgs" / "msg" / f"{name}.msg"
        for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)
        if prefix
    ]
    # Source layout: src/piezo_bringup/piezo_bringup/bagio.py -> src/piezo_msgs/msg.
    paths.append(Path(__file__).resolve().parents[2] / "piezo_msgs" / "msg" / f"{name}.msg")
    return paths


def _read_msg(name: str) -> str | None:
    """Return the text of ``piezo_msgs/msg/<name>.msg`` or None if not found."""
    for path in _msg_candidates(name):
        if path.is_file():
            return path.read_text(encoding="utf8")
    return None


def waveform_typestore(store: Stores = Stores.ROS2_JAZZY) -> Typestore:
    """Return a typestore with the piezo_msgs types registered.

    Parameters
    ----------
    store
        Base rosbags typestore (provides ``std_msgs/msg/Header`` etc.).

    Returns
    -------
    Typestore
        Typestore knowing ``piezo_msgs/msg/Waveform`` and the other piezo_msgs messages whose
        ``.msg`` files are found.

    """
    typestore = get_typestore(store)
    types = dict(get_types_from_msg(_read_msg("Waveform") or WAVEFORM_MSG, WAVEFORM_MSGTYPE))
    for name in PIEZO_MESSAGES:
        text = _read_msg(name)
        if text is not None:
            types.update(get_types_from_msg(text, f"piezo_msgs/msg/{name}"))
    typestore.register(types)
    return typestore


def qos_from_spec(spec: str) -> Qos:
    """Build a rosbags :class:`Qos` from a compact string.

    Parameters
    ----------
    spec
        Comma-separated tokens: ``reliable`` | ``best_effort``, ``keep_all`` |
        ``keep_last:<depth>``, optionally ``transient_local`` | ``volatile``.
        Example: ``"reliable,keep_last:100"``.

    Returns
    -------
    Qos
        Profile written to ``offered_qos_profiles`` in metadata.yaml.

    """
    reliability, history, depth, durability = QosReliability.RELIABLE, QosHistory.KEEP_ALL, 0, QosDurability.VOLATILE
    for raw in spec.split(","):
        token = raw.strip().lower()
        if token == "reliable":
            reliability = QosReliability.RELIABLE
        elif token == "best_effort":
            reliability = QosReliability.BEST_EFFORT
        elif token == "keep_all":
            history, depth = QosHistory.KEEP_ALL, 0
        elif token.startswith("keep_last:"):
            history, depth = QosHistory.KEEP_LAST, int(token.split(":", 1)[1])
        elif token in ("transient_local", "volatile"):
            durability = QosDurability[token.upper()]
        elif token:
            raise ValueError(f"unknown QoS token {token!r} in {spec!r}")
    # RMW_DURATION_INFINITE as Jazzy's rosbag2 records it for deadline/lifespan/lease.
    infinite = QosTime(sec=9223372036, nsec=854775807)
    return Qos(
        history=history,
        depth=depth,
        reliability=reliability,
        durability=durability,
        deadline=infinite,
        lifespan=infinite,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=infinite,
        avoid_ros_namespace_conventions=False,
    )


