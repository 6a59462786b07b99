"""Writing bags in rosbag2's own layout (Jazzy's `ros2 bag record`): file names, metadata 9, chunks.

Pure Python on top of :mod:`rosbags` (no rclpy): the recorder node writes its bags with
:class:`BagWriter`, and :func:`piezo_bringup.bagio.reindex` rewrites a bag with it.
"""

from __future__ import annotations

import contextlib
import os
import sqlite3
from collections.abc import Mapping, Sequence
from io import BytesIO, StringIO
from pathlib import Path
from types import TracebackType
from typing import cast

from rosbags.interfaces import (
    Connection,
    ConnectionExtRosbag2,
    Qos,
)
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionMode
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.rosbag2.storage_mcap import Channel, McapWriter, write_channel
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer
from rosbags.typesys.store import Typestore
from ruamel.yaml import YAML

from piezo_bringup.bagtypes import DEFAULT_QOS_SPEC, qos_from_spec, waveform_typestore

__all__ = ["METADATA_VERSION", "ROS_DISTRO", "BagWriter", "storage_file_name"]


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
