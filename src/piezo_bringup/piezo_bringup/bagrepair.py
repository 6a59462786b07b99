"""Reading and repairing bags a recorder could not close (crash, SIGKILL, full disk): pure Python.

A rosbag2 bag is a directory with ``metadata.yaml`` and the storage files. A recorder that dies
leaves no ``metadata.yaml``; its MCAP has no summary or footer (and its last chunk may be cut
short), its sqlite3 database may have a hot journal. What was stored before is still there:

- MCAP: the recorder closes a chunk at least every ``chunk_s`` (one second by default), so every
  chunk but the one being written is complete. :func:`scan_mcap` reads the records in order with
  the ``mcap`` library's stream reader and stops at the first incomplete one.
- sqlite3: the recorder commits at least every ``chunk_s``; :func:`scan_sqlite3` reads the
  committed rows (sqlite rolls an uncommitted transaction back when the file is opened).

:func:`scan_bag` gives the messages of either; ``bagio.reindex`` writes a complete bag from them
(``recorder --reindex BAG``, what ``ros2 bag reindex`` does for a bag without metadata.yaml), and
``bagio.load_waveforms`` falls back to :func:`scan_bag` when rosbags cannot open a bag.
"""

from __future__ import annotations

import shutil
import sqlite3
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

__all__ = ["BagError", "ScannedBag", "scan_bag", "scan_mcap", "scan_sqlite3", "storage_files"]


class BagError(RuntimeError):
    """A bag that holds nothing usable (no storage file, no message, unreadable)."""


@dataclass
class ScannedBag:
    """What a scan of the storage files found.

    Attributes
    ----------
    storage : str
        ``'mcap'`` or ``'sqlite3'``.
    topics : dict[str, str]
        Topic -> message type.
    messages : list of (topic, log_time_ns, cdr_bytes)
        In file order.
    complete : bool
        The storage file ended where it should (False: a cut-short tail was dropped).
    dropped_tail_bytes : int
        Bytes after the last complete record (MCAP).
    offered_qos : dict[str, str]
        Topic -> its ``offered_qos_profiles`` as the storage holds them (YAML text, version 8 or 9).
    type_hashes : dict[str, str]
        Topic -> its type description hash (``RIHS01_...``), where the storage holds one.

    """

    storage: str
    topics: dict[str, str] = field(default_factory=dict)
    offered_qos: dict[str, str] = field(default_factory=dict)
    type_hashes: dict[str, str] = field(default_factory=dict)
    messages: list[tuple[str, int, bytes]] = field(default_factory=list)
    complete: bool = True
    dropped_tail_bytes: int = 0

    def counts(self) -> dict[str, int]:
        out = dict.fromkeys(self.topics, 0)
        for topic, _, _ in self.messages:
            out[topic] += 1
        return out


def storage_files(bag: str | Path) -> list[Path]:
    """The storage files of a bag directory (or the file itself)."""
    bag = Path(bag)
    if bag.is_file():
        return [bag]
    return sorted([*bag.glob("*.mcap"), *bag.glob("*.db3")])


def _records(path: Path) -> Iterator:
    with open(path, "rb") as f:
        # Chunks are decompressed and their inner records (schemas, channels, messages) yielded.
        yield from StreamReader(f, skip_magic=False, emit_chunks=False, validate_crcs=True).records


def scan_mcap(path: str | Path) -> ScannedBag:
    """Every message of an MCAP file up to its first incomplete record."""
    path = Path(path)
    out = ScannedBag("mcap")
    schemas: dict[int, str] = {}
    channels: dict[int, str] = {}
    pending: list = []
    try:
        for rec in _records(path):
            if isinstance(rec, Schema):
                schemas[rec.id] = rec.name
            elif isinstance(rec, Channel):
                channels[rec.id] = rec.topic
                out.topics.setdefault(rec.topic, schemas.get(rec.schema_id, ""))
                _channel_extras(out, rec.topic, rec.metadata)
            elif isinstance(rec, Message):
                pending.append((rec.channel_id, rec.log_time, bytes(rec.data)))
    except (McapError, EOFError, ValueError, OSError):
        out.complete = False
    # A chunk is yielded record by record only once it decompressed whole (and its CRC matched),
    # so everything collected is complete; a cut-short chunk raises before any of its records.
    for cid, t, data in pending:
        if cid in channels:
            out.messages.append((channels[cid], t, data))
    if not out.complete:
        out.dropped_tail_bytes = max(0, path.stat().st_size - _last_good_offset(path))
    return out


def _channel_extras(out: ScannedBag, topic: str, metadata: dict) -> None:
    """Keep what rosbag2 stores with a channel: the offered QoS and the type description hash."""
    if metadata.get("offered_qos_profiles"):
        out.offered_qos.setdefault(topic, metadata["offered_qos_profiles"])
    if metadata.get("topic_type_hash"):
        out.type_hashes.setdefault(topic, metadata["topic_type_hash"])


def _last_good_offset(path: Path) -> int:
    """File offset after the last complete top-level record (for the report only)."""
    good = 8
    with open(path, "rb") as f:
        reader = StreamReader(f, skip_magic=False, emit_chunks=True)
        try:
            for _ in reader.records:
                good = f.tell()
        except (McapError, EOFError, ValueError, OSError):
            pass
    return good


def scan_sqlite3(path: str | Path) -> ScannedBag:
    """The committed messages of a rosbag2 sqlite3 database (works on a copy: the bag is not touched)."""
    path = Path(path)
    out = ScannedBag("sqlite3")
    with tempfile.TemporaryDirectory(prefix="piezo_bag_scan_") as tmp:
        # sqlite rolls back a hot journal on open; on a copy, so that reading never writes the bag.
        copy = Path(tmp) / path.name
        shutil.copy2(path, copy)
        journal = path.with_name(path.name + "-journal")
        if journal.exists():
            shutil.copy2(journal, Path(tmp) / journal.name)
            out.complete = False
        try:
            conn = sqlite3.connect(str(copy))
            try:
                columns = {row[1] for row in conn.execute("PRAGMA table_info(topics)")}
                # Schema 3 and older (before Iron) have no type_description_hash column.
                hashes = "type_description_hash" if "type_description_hash" in columns else "''"
                topics = {}
                for tid, name, mtype, qos, type_hash in conn.execute(
                        f"SELECT id, name, type, offered_qos_profiles, {hashes} FROM topics"):
                    topics[tid] = (name, mtype)
                    out.topics[name] = mtype
                    _channel_extras(out, name, {"offered_qos_profiles": qos, "topic_type_hash": type_hash})
                for tid, t, data in conn.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY id"):
                    if tid in topics:
                        out.messages.append((topics[tid][0], int(t), bytes(data)))
            finally:
                conn.close()
        except sqlite3.DatabaseError as exc:
            raise BagError(f"{path}: not a readable rosbag2 sqlite3 database ({exc})") from exc
    return out


def scan_bag(bag: str | Path) -> ScannedBag:
    """The messages of a bag's storage files, without metadata.yaml (one storage file)."""
    files = storage_files(bag)
    if not files:
        raise BagError(f"{bag}: no .mcap or .db3 storage file")
    if len(files) > 1:
        raise BagError(f"{bag}: {len(files)} storage files; split bags are not supported by the scan")
    f = files[0]
    return scan_mcap(f) if f.suffix == ".mcap" else scan_sqlite3(f)
