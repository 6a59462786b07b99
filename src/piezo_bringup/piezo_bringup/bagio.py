"""Loading ``piezo_msgs/msg/Waveform`` streams from rosbag2 bags (and the names bag users import).

Pure Python on top of :mod:`rosbags` (no rclpy), so the same code writes bags from
a recorder node (:mod:`piezo_bringup.bagwriter`, re-exported here) and reads them in offline
analysis or CI.  CDR bytes produced by
``rclpy.serialization.serialize_message`` and by ``rosbags`` are interchangeable.
"""

from __future__ import annotations

import shutil
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.errors import ReaderError
from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys.store import Typestore

from piezo_bringup.bagrepair import BagError, scan_bag
from piezo_bringup.bagtypes import (
    TRACKING_REPORT_MSGTYPE,
    WAVEFORM_MSG,
    WAVEFORM_MSGTYPE,
    qos_from_spec,
    waveform_typestore,
)
from piezo_bringup.bagwriter import BagWriter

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
