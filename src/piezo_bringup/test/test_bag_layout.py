"""Our bags in the layout Jazzy's ``ros2 bag record`` writes, read with the official ``mcap`` reader.

The reference layout (:data:`RECORD_LAYOUT`) was taken from a bag that ``ros2 bag record``
(rosbag2 0.26.5, Jazzy) wrote of the running graph: file names, the fields of metadata.yaml
in their order, the offered QoS as a list of mappings with the policies spelled out, and a
``RIHS01_`` type description hash per topic.
"""

import sqlite3

import numpy as np
import pytest
from mcap.reader import make_reader
from piezo_bringup.bagio import WAVEFORM_MSGTYPE, BagWriter, load_waveforms, reindex, waveform_typestore
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys.stores.ros2_jazzy import builtin_interfaces__msg__Time as Time
from rosbags.typesys.stores.ros2_jazzy import std_msgs__msg__Header as Header
from ruamel.yaml import YAML

TS = waveform_typestore()
Waveform = TS.types[WAVEFORM_MSGTYPE]
TOPICS = {"/piezo/desired_position": WAVEFORM_MSGTYPE, "/piezo/measured_position": WAVEFORM_MSGTYPE}
BLOCK = 256

#: What ``ros2 bag record -s <storage> -o <bag> ...`` of Jazzy writes (seen on a recording of the graph).
RECORD_LAYOUT = {
    "files": {"mcap": ["metadata.yaml", "{bag}_0.mcap"], "sqlite3": ["metadata.yaml", "{bag}_0.db3"]},
    "metadata_keys": ["version", "storage_identifier", "duration", "starting_time", "message_count",
                      "topics_with_message_count", "compression_format", "compression_mode",
                      "relative_file_paths", "files", "custom_data", "ros_distro"],
    "version": 9,
    "ros_distro": "jazzy",
    "topic_metadata_keys": ["name", "type", "serialization_format", "offered_qos_profiles",
                            "type_description_hash"],
    "qos_keys": ["history", "depth", "reliability", "durability", "deadline", "lifespan", "liveliness",
                 "liveliness_lease_duration", "avoid_ros_namespace_conventions"],
    "file_keys": ["path", "starting_time", "duration", "message_count"],
    # piezo_msgs/msg/Waveform as rclpy's type support hashes it (the same in rosbag2's bag).
    "waveform_hash": "RIHS01_",
    "mcap_channel_metadata_keys": ["offered_qos_profiles", "topic_type_hash"],
}


def block(topic_index, k):
    samples = np.cos(np.arange(k * BLOCK, (k + 1) * BLOCK) / 50.0) + topic_index
    msg = Waveform(header=Header(stamp=Time(sec=k, nanosec=0), frame_id=""), first_sample=k * BLOCK,
                   sample_rate=10_000.0, quantity="position", unit="um", samples=samples)
    return TS.serialize_cdr(msg, WAVEFORM_MSGTYPE)


def record_like_the_recorder(bag, storage="mcap", blocks=60, flush_every=7):
    """Write as recorder_node does: flush before the first message, then every few blocks, twice at the end."""
    with BagWriter(bag, storage=storage) as writer:
        for topic, msgtype in TOPICS.items():
            writer.add_topic(topic, msgtype, "reliable,keep_last:1000")
        writer.flush()
        for k in range(blocks):
            for i, topic in enumerate(TOPICS):
                writer.write_raw(topic, block(i, k), 10**9 + k * 25_600_000 + i)
            if k % flush_every == 0:
                writer.flush()
        writer.flush()
        writer.flush()   # nothing new since the last: must not make an empty chunk
    return bag


def mcap_file(bag):
    (path,) = bag.glob("*.mcap")
    return path


@pytest.mark.parametrize("flush_every", [1, 7, 1000])
def test_every_chunk_has_messages_and_a_message_index(tmp_path, flush_every):
    bag = record_like_the_recorder(tmp_path / "run", flush_every=flush_every)
    with open(mcap_file(bag), "rb") as f:
        summary = make_reader(f).get_summary()
    chunks = summary.chunk_indexes
    assert len(chunks) >= (1 if flush_every == 1000 else 60 // flush_every)
    for chunk in chunks:
        # What Jazzy's reader (mcap 1.3.0) checks on the first chunk before it reads in time order.
        assert chunk.message_index_length > 0, chunk
        assert set(chunk.message_index_offsets) == {1, 2}
        assert chunk.message_start_time <= chunk.message_end_time
    assert sum(summary.statistics.channel_message_counts.values()) == 120


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_log_time_order_returns_every_message(tmp_path, storage):
    bag = record_like_the_recorder(tmp_path / "run", storage=storage)
    if storage == "mcap":
        with open(mcap_file(bag), "rb") as f:
            got = [(c.topic, m.log_time) for _, c, m in make_reader(f).iter_messages(log_time_order=True)]
    else:
        (db,) = bag.glob("*.db3")
        with sqlite3.connect(db) as conn:
            got = list(conn.execute("SELECT t.name, m.timestamp FROM messages m JOIN topics t ON t.id = m.topic_id "
                                    "ORDER BY m.timestamp"))
    expected = [(topic, 10**9 + k * 25_600_000 + i) for k in range(60) for i, topic in enumerate(TOPICS)]
    assert got == expected
    series = load_waveforms(bag)
    assert {t: s.n_blocks for t, s in series.items()} == dict.fromkeys(TOPICS, 60)


def metadata(bag):
    return YAML(typ="safe").load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_file_names_and_metadata_are_those_of_ros2_bag_record(tmp_path, storage):
    bag = record_like_the_recorder(tmp_path / "run", storage=storage)
    assert sorted(p.name for p in bag.iterdir()) == [n.format(bag="run") for n in RECORD_LAYOUT["files"][storage]]
    meta = metadata(bag)
    assert list(meta) == RECORD_LAYOUT["metadata_keys"]
    assert meta["version"] == RECORD_LAYOUT["version"] and meta["ros_distro"] == RECORD_LAYOUT["ros_distro"]
    assert meta["storage_identifier"] == storage and meta["message_count"] == 120
    assert meta["relative_file_paths"] == [f"run_0.{'mcap' if storage == 'mcap' else 'db3'}"]
    (file_info,) = meta["files"]
    assert list(file_info) == RECORD_LAYOUT["file_keys"] and file_info["message_count"] == 120
    assert meta["starting_time"] == {"nanoseconds_since_epoch": 10**9}
    assert meta["duration"] == {"nanoseconds": 59 * 25_600_000 + 1}
    assert [t["topic_metadata"]["name"] for t in meta["topics_with_message_count"]] == list(TOPICS)
    for info in meta["topics_with_message_count"]:
        topic = info["topic_metadata"]
        assert list(topic) == RECORD_LAYOUT["topic_metadata_keys"] and info["message_count"] == 60
        (qos,) = topic["offered_qos_profiles"]
        assert list(qos) == RECORD_LAYOUT["qos_keys"]
        assert (qos["history"], qos["depth"], qos["reliability"], qos["durability"], qos["liveliness"]) == \
            ("keep_last", 1000, "reliable", "volatile", "automatic")
        assert qos["deadline"] == {"sec": 9223372036, "nsec": 854775807}
        assert topic["type_description_hash"] == TS.hash_rihs01(WAVEFORM_MSGTYPE)
        assert topic["type_description_hash"].startswith(RECORD_LAYOUT["waveform_hash"])
    if storage == "mcap":
        with open(mcap_file(bag), "rb") as f:
            reader = make_reader(f)
            channels = reader.get_summary().channels.values()
            embedded = {m.name: m.metadata for m in reader.iter_metadata()}
        for channel in channels:
            assert list(channel.metadata) == RECORD_LAYOUT["mcap_channel_metadata_keys"]
            assert channel.metadata["topic_type_hash"] == TS.hash_rihs01(WAVEFORM_MSGTYPE)
        # rosbag2 keeps a copy of the metadata in the file; `ros2 bag reindex` reads it back.
        inner = YAML(typ="safe").load(embedded["rosbag2"]["serialized_metadata"])
        assert inner["version"] == 9 and inner["ros_distro"] == "jazzy"
    else:
        (db,) = bag.glob("*.db3")
        with sqlite3.connect(db) as conn:
            assert list(conn.execute("SELECT schema_version, ros_distro FROM schema")) == [(4, "jazzy")]
            assert [v for (v,) in conn.execute("SELECT metadata_version FROM metadata")] == [9]


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_reindex_gives_back_the_same_metadata(tmp_path, storage):
    bag = record_like_the_recorder(tmp_path / "run", storage=storage)
    before = metadata(bag)
    report = reindex(bag)
    assert report["counts"] == dict.fromkeys(TOPICS, 60)
    assert metadata(bag) == before
    assert sorted(p.name for p in bag.iterdir()) == sorted(p.name for p in (tmp_path / "run.unindexed").iterdir())


def old_layout_bag(path, storage):
    """A bag as BagWriter wrote them before: rosbags' naming, metadata version 8, an early flush (MCAP)."""
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    writer = Writer(path, version=8, storage_plugin=plugin)
    writer.open()
    conns = [writer.add_connection(t, m, typestore=TS) for t, m in TOPICS.items()]
    if storage == "mcap":
        writer.storage.close_chunk()   # the chunk of schemas and channels only, that Jazzy's reader refuses
    for k in range(20):
        for i, conn in enumerate(conns):
            writer.write(conn, 10**9 + k * 1000 + i, block(i, k))
    writer.close()
    return path


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_bags_of_the_old_layout_load_and_reindex_upgrades_them(tmp_path, storage):
    bag = old_layout_bag(tmp_path / "old", storage)
    suffix = "mcap" if storage == "mcap" else "db3"
    assert (bag / f"old.{suffix}").is_file() and metadata(bag)["version"] == 8
    assert {t: s.n_blocks for t, s in load_waveforms(bag).items()} == dict.fromkeys(TOPICS, 20)
    reindex(bag)
    meta = metadata(bag)
    assert meta["version"] == 9 and meta["ros_distro"] == "jazzy"
    assert meta["relative_file_paths"] == [f"old_0.{suffix}"] and meta["message_count"] == 40
    assert {t: s.n_blocks for t, s in load_waveforms(bag).items()} == dict.fromkeys(TOPICS, 20)
    if storage == "mcap":
        with open(bag / "old_0.mcap", "rb") as f:
            chunks = make_reader(f).get_summary().chunk_indexes
        assert chunks and all(c.message_index_length > 0 for c in chunks)


def test_a_bag_without_messages_has_no_chunk_but_lists_its_topics(tmp_path):
    bag = tmp_path / "quiet"
    with BagWriter(bag) as writer:
        for topic, msgtype in TOPICS.items():
            writer.add_topic(topic, msgtype)
        writer.flush()
    with open(mcap_file(bag), "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary.chunk_indexes == []          # no chunk of schemas and channels alone
    assert sorted(c.topic for c in summary.channels.values()) == sorted(TOPICS)
    assert metadata(bag)["message_count"] == 0
