"""Rosbag2 recording and loading of ``piezo_msgs/msg/Waveform`` streams.

Pure Python on top of :mod:`rosbags` (no rclpy), so the same code writes bags from
a recorder node and reads them in offline analysis or CI.  CDR bytes produced by
``rclpy.serialization.serialize_message`` and by ``rosbags`` are interchangeable.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import sqlite3
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from io import BytesIO, StringIO
from pathlib import Path
from types import TracebackType
from typing import cast

import numpy as np
from rosbags.interfaces import (
    Connection,
    ConnectionExtRosbag2,
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionMode
from rosbags.rosbag2.errors import ReaderError
from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos
from rosbags.rosbag2.storage_mcap import Channel, McapWriter, write_channel
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore
from ruamel.yaml import YAML

from piezo_bringup.bagrepair import BagError, scan_bag

__all__ = [
    "BagError",
    "WAVEFORM_MSGTYPE",
    "TRACKING_REPORT_MSGTYPE",
    "WAVEFORM_MSG",
    "BagWriter",
    "WaveformSeries",
    "bag_summary",
    "load_waveforms",
    "qos_from_spec",
    "reindex",
    "waveform_typestore",
]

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


#: What metadata.yaml says: Jazzy's rosbag2 (0.26) writes and reads version 9.
METADATA_VERSION = 9
ROS_DISTRO = "jazzy"


def storage_file_name(bag: Path, storage: str, index: int = 0) -> str:
    """The name rosbag2 gives the ``index``-th storage file of a bag: ``<bag>_<index>.mcap|.db3``.

    ``ros2 bag reindex`` finds a bag's files by this pattern only.
    """
    return f"{Path(bag).name}_{int(index)}.{'mcap' if storage == 'mcap' else 'db3'}"


class _McapStorage(McapWriter):
    """rosbags' MCAP storage, made to look like rosbag2's own.

    - The file is ``<bag>_0.mcap``.
    - A chunk is closed only when it holds messages. The schema and channel records wait in the
      pending chunk for the first messages (the summary repeats them anyway): the MCAP reader of
      Jazzy's rosbag2 (mcap 1.3.0) looks at the first chunk index alone, and one without a message
      index makes it refuse the whole file for time-ordered reading (``ros2 bag play`` then plays
      nothing).
    - Each channel carries ``topic_type_hash`` beside ``offered_qos_profiles``, where
      ``ros2 bag reindex`` takes the type description hash from.
    """

    def __init__(self, path: Path, compression: CompressionMode) -> None:
        super().__init__(path, compression)
        named = path / storage_file_name(path, "mcap")
        os.replace(self.path, named)     # the file is open; the name only changes
        self.path = named

    def add_connection(self, connection: Connection, offered_qos_profiles: str) -> None:
        # The channel's metadata is a map<string, string>: each key and value a uint32 length and the
        # bytes (write_channel adds the map's own byte length).
        metadata = BytesIO()
        for key, value in (("offered_qos_profiles", offered_qos_profiles), ("topic_type_hash", connection.digest)):
            encoded_key, encoded_value = key.encode(), value.encode()
            metadata.write(len(encoded_key).to_bytes(4, "little") + encoded_key)
            metadata.write(len(encoded_value).to_bytes(4, "little") + encoded_value)
        channel = Channel(connection.id, connection.msgtype, connection.topic,
                          cast("ConnectionExtRosbag2", connection.ext).serialization_format, metadata.getvalue())
        self.channels.append(channel)
        self.channel_stats[connection.id] = 0
        write_channel(self.chunk.bio, channel, self.schemas)

    def holds_messages(self) -> bool:
        """True if the pending chunk holds at least one message."""
        return bool(self.chunk.msgs)

    def close_chunk(self) -> None:
        if self.holds_messages():
            super().close_chunk()


class _Sqlite3Storage(Sqlite3Writer):
    """rosbags' sqlite3 storage with rosbag2's file name and ``ros_distro`` in its schema table."""

    SQLITE_SCHEMA = Sqlite3Writer.SQLITE_SCHEMA.replace("'rosbags'", f"'{ROS_DISTRO}'")

    def __init__(self, path: Path, compression: CompressionMode) -> None:
        if compression != CompressionMode.NONE:
            raise ValueError("the sqlite3 storage is written uncompressed")
        self.path = path / storage_file_name(path, "sqlite3")
        self.conn = sqlite3.connect(f"file:{self.path}", uri=True)
        self.conn.executescript(self.SQLITE_SCHEMA)
        self.cursor = self.conn.cursor()


def _duration(ns: int) -> dict:
    return {"nanoseconds": int(ns)}


def _time(ns: int) -> dict:
    return {"nanoseconds_since_epoch": int(ns)}


class _Rosbag2Writer(Writer):
    """rosbags' Writer with the storages above and the metadata ``ros2 bag record`` writes (version 9)."""

    STORAGE_PLUGINS = {StoragePlugin.MCAP: _McapStorage, StoragePlugin.SQLITE3: _Sqlite3Storage}

    def metadata(self) -> dict:
        """The ``rosbag2_bagfile_information`` mapping, field for field in rosbag2's order."""
        assert self.storage is not None
        count = sum(self.counts.values())
        start = self.min_timestamp
        duration = max(0, self.max_timestamp - self.min_timestamp)
        name = self.storage.path.name
        return {
            "version": METADATA_VERSION,
            "storage_identifier": self.storage_plugin.name.lower(),
            "duration": _duration(duration),
            "starting_time": _time(start),
            "message_count": count,
            "topics_with_message_count": [
                {"topic_metadata": {"name": c.topic, "type": c.msgtype,
                                    "serialization_format": c.ext.serialization_format,
                                    "offered_qos_profiles": dump_qos_v9(c.ext.offered_qos_profiles),
                                    "type_description_hash": c.digest},
                 "message_count": self.counts[c.id]}
                for c in self.connections if isinstance(c.ext, ConnectionExtRosbag2)
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [name],
            "files": [{"path": name, "starting_time": _time(start), "duration": _duration(duration),
                       "message_count": count}],
            "custom_data": None,
            "ros_distro": ROS_DISTRO,
        }

    def close(self) -> None:
        """Close the storage (MCAP: summary and the ``rosbag2`` metadata record) and write metadata.yaml."""
        assert self.storage is not None
        info = self.metadata()
        yaml = YAML()   # round-trip dumper: keeps rosbag2's field order (the safe one sorts)
        yaml.default_flow_style = False
        yaml.indent(mapping=2, sequence=4, offset=2)
        yaml.width = 4096           # a type hash stays on its line
        embedded = StringIO()
        yaml.dump(info, embedded)
        self.storage.close(METADATA_VERSION, embedded.getvalue().strip())
        self.storage = None
        text = StringIO()
        yaml.dump({"rosbag2_bagfile_information": info}, text)
        tmp = self.metapath.with_suffix(".yaml.tmp")
        tmp.write_text(text.getvalue(), "utf8")
        tmp.replace(self.metapath)


class BagWriter:
    """Context manager writing serialized messages into a new rosbag2 bag.

    The bag is laid out as ``ros2 bag record`` of Jazzy lays one out: ``<bag>/<bag>_0.mcap`` (or
    ``_0.db3``) and a version 9 ``metadata.yaml`` with each topic's offered QoS and type
    description hash, ``ros_distro: jazzy``; every MCAP chunk holds messages and their index.

    Parameters
    ----------
    path
        Bag directory to create (must not exist).
    storage
        ``"mcap"`` or ``"sqlite3"``.
    topics
        Topic name -> message type, registered on open.  More can be added with
        :meth:`add_topic`.
    offered_qos
        Optional topic name -> QoS spec string (see :func:`qos_from_spec`); topics
        not listed get :data:`DEFAULT_QOS_SPEC`.
    typestore
        Typestore providing message definitions; default :func:`waveform_typestore`.

    Attributes
    ----------
    counts : dict[str, int]
        Messages written per topic.
    offered_qos : dict[str, str]
        QoS spec string recorded per topic (``"recorded"`` where the profiles were given as such).

    """

    def __init__(
        self,
        path: str | Path,
        storage: str = "mcap",
        topics: Mapping[str, str] | None = None,
        offered_qos: Mapping[str, str] | None = None,
        typestore: Typestore | None = None,
    ) -> None:
        plugins = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
        if storage not in plugins:
            raise ValueError(f"storage must be one of {sorted(plugins)}, got {storage!r}")
        self.path = Path(path)
        self.storage = storage
        self.typestore = typestore if typestore is not None else waveform_typestore()
        self.counts: dict[str, int] = {}
        self.offered_qos: dict[str, str] = {}
        self._qos_requested = dict(offered_qos or {})
        self._initial_topics = dict(topics or {})
        self._connections: dict[str, Connection] = {}
        self._writer = _Rosbag2Writer(self.path, version=METADATA_VERSION, storage_plugin=plugins[storage])
        self._open = False

    def open(self) -> BagWriter:
        """Create the bag directory and register the initial topics."""
        self._writer.open()
        self._open = True
        for topic, msgtype in self._initial_topics.items():
            self.add_topic(topic, msgtype, self._qos_requested.get(topic))
        return self

    def add_topic(self, topic: str, msgtype: str, offered_qos: str | None = None, *,
                  qos_profiles: Sequence[Qos] | None = None, type_description_hash: str | None = None) -> None:
        """Register a topic (one connection per topic).

        Parameters
        ----------
        topic
            Topic name.
        msgtype
            ROS 2 message type, e.g. ``"piezo_msgs/msg/Waveform"``.
        offered_qos
            QoS spec string; default :data:`DEFAULT_QOS_SPEC`.
        qos_profiles
            The offered profiles themselves (as a bag being rewritten recorded them); they win over
            ``offered_qos``.
        type_description_hash
            ``RIHS01_...`` hash to record; default the typestore's hash of ``msgtype``.

        """
        if topic in self._connections:
            raise ValueError(f"topic {topic!r} already registered")
        spec = offered_qos or DEFAULT_QOS_SPEC
        profiles = list(qos_profiles) if qos_profiles is not None else [qos_from_spec(spec)]
        if type_description_hash:
            msgdef, _ = self.typestore.generate_msgdef(msgtype, ros_version=2)
            conn = self._writer.add_connection(topic, msgtype, msgdef=msgdef, rihs01=type_description_hash,
                                               offered_qos_profiles=profiles)
        else:
            conn = self._writer.add_connection(topic, msgtype, typestore=self.typestore,
                                               offered_qos_profiles=profiles)
        self._connections[topic] = conn
        self.counts[topic] = 0
        self.offered_qos[topic] = "recorded" if qos_profiles is not None else spec

    def write_raw(self, topic: str, cdr_bytes: bytes | memoryview, timestamp_ns: int) -> None:
        """Write one already-serialized (CDR) message.

        Parameters
        ----------
        topic
            Registered topic.
        cdr_bytes
            CDR payload incl. encapsulation header, e.g. from ``serialize_message``.
        timestamp_ns
            Receive (log) time in ns.

        """
        self._writer.write(self._connections[topic], int(timestamp_ns), cdr_bytes)
        self.counts[topic] += 1

    def flush(self) -> None:
        """Put the messages written so far on disk in a form a crash cannot take back.

        MCAP: the pending chunk is closed if it holds messages (a complete chunk with its message
        index, readable without the summary that only :meth:`close` writes) and the file flushed;
        sqlite3: the transaction is committed. The recorder calls this at least every ``chunk_s``.
        """
        storage = getattr(self._writer, "storage", None)
        if not self._open or storage is None:
            return
        if self.storage == "mcap":
            storage.close_chunk()       # a no-op without messages (see _McapStorage)
            storage.bio.flush()
        else:
            storage.conn.commit()

    def abort(self) -> None:
        """Stop writing without finalising (after a storage error): what was flushed stays readable."""
        if self._open:
            self._open = False
            storage = getattr(self._writer, "storage", None)
            if storage is not None and self.storage == "mcap":
                # rosbags' abort would delete nothing but also close quietly; the file keeps its
                # complete chunks (bagio.load_waveforms and reindex read them).
                with contextlib.suppress(OSError):
                    storage.bio.close()
            elif storage is not None:
                with contextlib.suppress(Exception):
                    storage.conn.close()

    def write_message(self, topic: str, msg: object, timestamp_ns: int) -> None:
        """Serialize a rosbags message object with the typestore and write it."""
        conn = self._connections[topic]
        self.write_raw(topic, self.typestore.serialize_cdr(msg, conn.msgtype), timestamp_ns)

    def close(self) -> None:
        """Finalise storage and write metadata.yaml (idempotent)."""
        if self._open:
            self._open = False
            self._writer.close()

    def __enter__(self) -> BagWriter:
        return self.open()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        # Finalise even on error: a recorder crash must keep what was already recorded.
        self.close()


@dataclass
class WaveformSeries:
    """A Waveform topic reassembled onto the shared sample clock.

    Attributes
    ----------
    first_sample : int
        Sample index of ``samples[0]`` (first sample of the earliest block).
    samples : numpy.ndarray
        float64, contiguous from ``first_sample``; NaN where no block covered the index.
    sample_rate : float
        Hz.
    quantity, unit : str
        As in the messages.
    n_blocks : int
        Distinct blocks used (duplicates dropped).
    gaps : list[tuple[int, int]]
        ``(start_sample, length)`` of each index range no block covered.
    stamps_ns : numpy.ndarray
        int64 header stamp of each block, in first_sample order.
    block_first_samples : numpy.ndarray
        int64 first_sample of each block, same order as ``stamps_ns``.
    duplicates : int
        Blocks dropped because their first_sample was already seen.

    """

    first_sample: int
    samples: np.ndarray
    sample_rate: float
    quantity: str
    unit: str
    n_blocks: int
    gaps: list[tuple[int, int]] = field(default_factory=list)
    stamps_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    block_first_samples: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    duplicates: int = 0

    @property
    def end_sample(self) -> int:
        """One past the last sample index."""
        return self.first_sample + len(self.samples)


def _assemble(blocks: list[tuple[int, np.ndarray, int]], meta: tuple[float, str, str]) -> WaveformSeries:
    """Place blocks ``(first_sample, samples, stamp_ns)`` on one index axis."""
    blocks.sort(key=lambda b: b[0])  # stable: the first received copy of a duplicate wins
    unique: list[tuple[int, np.ndarray, int]] = []
    for block in blocks:
        if unique and block[0] == unique[-1][0]:
            continue
        unique.append(block)
    start = unique[0][0]
    end = max(b[0] + len(b[1]) for b in unique)
    samples = np.full(end - start, np.nan)
    covered = np.zeros(end - start, bool)
    for first, data, _ in unique:
        sl = slice(first - start, first - start + len(data))
        # Overlaps (should not happen with contiguous blocks): keep the earlier block's samples.
        fresh = ~covered[sl]
        samples[sl][fresh] = data[fresh]
        covered[sl] = True
    edges = np.flatnonzero(np.diff(np.concatenate(([1], covered.astype(np.int8), [1]))))
    gaps = [(start + int(a), int(b - a)) for a, b in zip(edges[::2], edges[1::2])]
    return WaveformSeries(
        first_sample=start,
        samples=samples,
        sample_rate=meta[0],
        quantity=meta[1],
        unit=meta[2],
        n_blocks=len(unique),
        gaps=gaps,
        stamps_ns=np.array([b[2] for b in unique], np.int64),
        block_first_samples=np.array([b[0] for b in unique], np.int64),
        duplicates=len(blocks) - len(unique),
    )


def load_waveforms(
    bag_path: str | Path, topics: Sequence[str] | None = None, typestore: Typestore | None = None
) -> dict[str, WaveformSeries]:
    """Load Waveform topics of a bag as gap-marked contiguous series.

    Parameters
    ----------
    bag_path
        Bag directory (or a single .mcap/.db3 file).
    topics
        Topics to load; default all topics of type ``piezo_msgs/msg/Waveform``.
    typestore
        Default :func:`waveform_typestore`.

    Returns
    -------
    dict[str, WaveformSeries]
        Only topics that have at least one message.

    A bag without metadata.yaml (its recorder was killed, or the disk was full) is read from its
    storage file directly (complete MCAP chunks, committed sqlite3 rows), with a RuntimeWarning.

    Raises
    ------
    ValueError
        If sample_rate, quantity or unit change within a topic.
    BagError
        If the bag holds no message on the requested topics (empty, or nothing recoverable).

    """
    typestore = typestore if typestore is not None else waveform_typestore()
    blocks: dict[str, list[tuple[int, np.ndarray, int]]] = {}
    meta: dict[str, tuple[float, str, str]] = {}

    def wanted(topic: str, msgtype: str) -> bool:
        return topic in topics if topics is not None else msgtype == WAVEFORM_MSGTYPE

    def add(topic: str, msgtype: str, raw) -> None:
        msg = typestore.deserialize_cdr(raw, msgtype)
        this = (float(msg.sample_rate), str(msg.quantity), str(msg.unit))  # type: ignore[attr-defined]
        if meta.setdefault(topic, this) != this:
            raise ValueError(f"{topic}: stream metadata changed from {meta[topic]} to {this}")
        stamp = msg.header.stamp  # type: ignore[attr-defined]
        blocks.setdefault(topic, []).append(
            (
                int(msg.first_sample),  # type: ignore[attr-defined]
                np.asarray(msg.samples, dtype=np.float64),  # type: ignore[attr-defined]
                int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec),
            )
        )

    try:
        with Reader(bag_path) as reader:
            conns = [c for c in reader.connections if wanted(c.topic, c.msgtype)]
            for conn, _, raw in reader.messages(connections=conns):
                add(conn.topic, conn.msgtype, raw)
    except (ReaderError, FileNotFoundError, KeyError, ValueError) as exc:
        if isinstance(exc, ValueError) and "stream metadata changed" in str(exc):
            raise
        # A bag its recorder could not close (crash, full disk): read the storage file itself.
        blocks.clear()
        meta.clear()
        scanned = scan_bag(bag_path)
        warnings.warn(f"{bag_path}: {exc}; read {len(scanned.messages)} messages from the storage file "
                      f"directly{'' if scanned.complete else ' (a cut-short tail was dropped)'}; "
                      "`recorder --reindex` repairs the bag", RuntimeWarning, stacklevel=2)
        for topic, _, raw in scanned.messages:
            msgtype = scanned.topics[topic]
            if wanted(topic, msgtype):
                add(topic, msgtype, raw)
    if not blocks:
        what = f"topics {list(topics)}" if topics is not None else "Waveform topics"
        raise BagError(f"{bag_path}: no message on its {what}: an empty or broken bag")
    return {topic: _assemble(b, meta[topic]) for topic, b in blocks.items()}


def reindex(bag: str | Path, typestore: Typestore | None = None) -> dict:
    """Rewrite a bag its recorder could not close into a complete one; return what was recovered.

    What ``ros2 bag reindex`` does for a bag without ``metadata.yaml``, and more: an MCAP without
    summary or with a cut-short last chunk, an sqlite3 database with a hot journal. The recovered
    messages go into a new bag of the same storage, in the layout :class:`BagWriter` writes (so a
    bag of an older layout, ``<bag>.mcap`` and metadata version 8, is upgraded), with each topic's
    offered QoS and type description hash as the storage file recorded them; the original
    directory is kept beside it as ``<bag>.unindexed`` until you delete it.
    """
    bag = Path(bag)
    scanned = scan_bag(bag)
    if not scanned.messages:
        raise BagError(f"{bag}: no complete message to recover")
    staging = bag.with_name(bag.name + ".reindexing")
    if staging.exists():
        shutil.rmtree(staging)
    staging.mkdir()
    tmp = staging / bag.name   # the storage file is named after the bag directory
    with BagWriter(tmp, storage=scanned.storage, typestore=typestore) as writer:
        for topic, msgtype in scanned.topics.items():
            # Offered QoS and type hash as recorded (what `ros2 bag reindex` reports from the file).
            recorded_qos = parse_qos(scanned.offered_qos.get(topic, "")) or None
            writer.add_topic(topic, msgtype, qos_profiles=recorded_qos,
                             type_description_hash=scanned.type_hashes.get(topic))
        for topic, t, data in scanned.messages:
            writer.write_raw(topic, data, t)
    kept = bag.with_name(bag.name + ".unindexed")
    if kept.exists():
        shutil.rmtree(kept)
    bag.rename(kept)
    tmp.rename(bag)
    staging.rmdir()
    return {"bag": str(bag), "storage": scanned.storage, "counts": scanned.counts(),
            "complete_input": scanned.complete, "dropped_tail_bytes": scanned.dropped_tail_bytes,
            "original": str(kept)}


def bag_summary(path: str | Path) -> dict[str, dict[str, object]]:
    """Return ``{topic: {"count": int, "msgtype": str}}`` as reported by rosbags' Reader."""
    with Reader(path) as reader:
        return {name: {"count": info.msgcount, "msgtype": info.msgtype} for name, info in reader.topics.items()}
