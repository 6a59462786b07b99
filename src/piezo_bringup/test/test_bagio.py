"""Round-trip tests of Waveform bag writing/loading with rosbags."""

import numpy as np
import pytest
from piezo_bringup.bagio import (
    WAVEFORM_MSGTYPE,
    BagWriter,
    bag_summary,
    load_waveforms,
    qos_from_spec,
    waveform_typestore,
)
from rosbags.rosbag2 import Reader, WriterError
from rosbags.typesys.stores.ros2_jazzy import builtin_interfaces__msg__Time as Time
from rosbags.typesys.stores.ros2_jazzy import std_msgs__msg__Header as Header
from ruamel.yaml import YAML

RATE = 10_000.0
TS = waveform_typestore()
Waveform = TS.types[WAVEFORM_MSGTYPE]


def wf(first, samples, quantity="position", unit="um"):
    t_ns = int(first / RATE * 1e9)
    hdr = Header(stamp=Time(sec=t_ns // 10**9, nanosec=t_ns % 10**9), frame_id="stage")
    return Waveform(
        header=hdr,
        first_sample=first,
        sample_rate=RATE,
        quantity=quantity,
        unit=unit,
        samples=np.asarray(samples, np.float64),
    )


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_write_then_load_identical_samples(tmp_path, storage):
    rng = np.random.default_rng(0)
    x = rng.standard_normal(10 * 256)
    v = rng.standard_normal(4 * 100)
    bag = tmp_path / "bag"
    topics = {"/position": WAVEFORM_MSGTYPE, "/voltage": WAVEFORM_MSGTYPE}
    with BagWriter(bag, storage=storage, topics=topics, offered_qos={"/voltage": "reliable,keep_last:50"}) as w:
        order = [3, 0, 1, 2, 5, 4, 7, 6, 8, 9, 4]  # out of order + one duplicate
        for j in order:
            w.write_message("/position", wf(j * 256, x[j * 256 : (j + 1) * 256]), 1000 + j)
        for j in range(4):
            # rclpy's serialize_message yields the same CDR bytes; write_raw takes them verbatim.
            raw = TS.serialize_cdr(wf(j * 100, v[j * 100 : (j + 1) * 100], "voltage", "V"), WAVEFORM_MSGTYPE)
            w.write_raw("/voltage", bytes(raw), 2000 + j)
    assert w.counts == {"/position": 11, "/voltage": 4}
    assert w.offered_qos["/voltage"] == "reliable,keep_last:50"

    series = load_waveforms(bag)
    pos, vol = series["/position"], series["/voltage"]
    assert np.array_equal(pos.samples, x) and pos.first_sample == 0 and pos.gaps == []
    assert pos.n_blocks == 10 and pos.duplicates == 1
    assert np.array_equal(pos.block_first_samples, np.arange(10) * 256)
    assert np.array_equal(pos.stamps_ns, (np.arange(10) * 256 / RATE * 1e9).astype(np.int64))
    assert np.array_equal(vol.samples, v) and vol.quantity == "voltage" and vol.unit == "V"
    assert pos.sample_rate == RATE
    assert set(load_waveforms(bag, topics=["/voltage"])) == {"/voltage"}


def test_missing_blocks_become_nan_gaps(tmp_path):
    x = np.arange(1000, 1000 + 8 * 50, dtype=np.float64)
    bag = tmp_path / "gap"
    with BagWriter(bag, topics={"/y": WAVEFORM_MSGTYPE}) as w:
        for j in [0, 1, 3, 4, 7]:
            w.write_message("/y", wf(500 + j * 50, x[j * 50 : (j + 1) * 50]), j)
    s = load_waveforms(bag)["/y"]
    assert s.first_sample == 500 and len(s.samples) == 8 * 50
    assert s.gaps == [(600, 50), (750, 100)]
    assert np.count_nonzero(np.isnan(s.samples)) == 150
    ok = ~np.isnan(s.samples)
    assert np.array_equal(s.samples[ok], x[ok])


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_bag_is_a_valid_rosbag2_bag(tmp_path, storage):
    bag = tmp_path / "b"
    with BagWriter(bag, storage=storage, topics={"/y": WAVEFORM_MSGTYPE}) as w:
        for j in range(7):
            w.write_message("/y", wf(j * 10, np.zeros(10)), 10**9 + j)
    meta = YAML(typ="safe").load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == storage and meta["message_count"] == 7
    (tm,) = meta["topics_with_message_count"]
    assert tm["topic_metadata"]["name"] == "/y" and tm["topic_metadata"]["type"] == WAVEFORM_MSGTYPE
    assert tm["message_count"] == 7
    (qos,) = tm["topic_metadata"]["offered_qos_profiles"]  # v9: a list of mappings, names spelled out
    assert qos["reliability"] == "reliable" and qos["history"] == "keep_all"
    assert (bag / meta["relative_file_paths"][0]).is_file()
    with Reader(bag) as r:
        (conn,) = r.connections
        assert conn.msgtype == WAVEFORM_MSGTYPE and r.message_count == 7
        assert "float64[] samples" in conn.msgdef.data
    assert bag_summary(bag) == {"/y": {"count": 7, "msgtype": WAVEFORM_MSGTYPE}}


def test_qos_spec_parsing():
    q = qos_from_spec("best_effort,keep_last:10")
    assert q.reliability.name == "BEST_EFFORT" and q.history.name == "KEEP_LAST" and q.depth == 10
    assert qos_from_spec("reliable,keep_all").history.name == "KEEP_ALL"
    with pytest.raises(ValueError):
        qos_from_spec("fast")


def test_writer_refuses_existing_path_and_bad_storage(tmp_path):
    with pytest.raises(ValueError):
        BagWriter(tmp_path / "x", storage="rosbag1")
    with pytest.raises(WriterError):  # never overwrite a recording
        BagWriter(tmp_path)
