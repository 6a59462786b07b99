"""Bags a recorder could not close: flushed chunks survive a crash, the loader reads them, reindex repairs."""

import shutil
import warnings

import numpy as np
import pytest
from piezo_bringup.bagio import WAVEFORM_MSGTYPE, BagError, BagWriter, load_waveforms, reindex, waveform_typestore
from piezo_bringup.bagrepair import scan_bag
from rosbags.rosbag2 import Reader
from rosbags.typesys.stores.ros2_jazzy import builtin_interfaces__msg__Time as Time
from rosbags.typesys.stores.ros2_jazzy import std_msgs__msg__Header as Header

TS = waveform_typestore()
Waveform = TS.types[WAVEFORM_MSGTYPE]
TOPIC = "/piezo/measured_position"
BLOCK = 1024


def block(k):
    samples = np.sin(np.arange(k * BLOCK, (k + 1) * BLOCK) / 300.0)
    msg = Waveform(header=Header(stamp=Time(sec=k, nanosec=0), frame_id=""), first_sample=k * BLOCK,
                   sample_rate=63000.0, quantity="position", unit="um", samples=samples)
    return TS.serialize_cdr(msg, WAVEFORM_MSGTYPE), samples


def crashed_bag(tmp_path, storage, n_flushed, n_pending):
    """A bag whose writer flushed ``n_flushed`` blocks, wrote ``n_pending`` more, then 'died' (copied as is)."""
    live = tmp_path / "live"
    writer = BagWriter(live, storage=storage).open()
    writer.add_topic(TOPIC, WAVEFORM_MSGTYPE)
    for k in range(n_flushed):
        writer.write_raw(TOPIC, block(k)[0], k)
    writer.flush()
    for k in range(n_flushed, n_flushed + n_pending):
        writer.write_raw(TOPIC, block(k)[0], k)
    if storage == "mcap":
        writer._writer.storage.bio.flush()  # a crash leaves whatever the OS had: all but the open chunk
    dead = tmp_path / "dead"
    shutil.copytree(live, dead)          # the files as they are on disk at the crash, no metadata.yaml
    writer.abort()
    return dead


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_flushed_blocks_survive_a_crash_and_the_loader_reads_them(tmp_path, storage):
    bag = crashed_bag(tmp_path, storage, n_flushed=300, n_pending=40)
    assert not (bag / "metadata.yaml").exists()
    with pytest.warns(RuntimeWarning, match="recorder --reindex"):
        series = load_waveforms(bag)[TOPIC]
    # Everything flushed is there, contiguous from 0, sample for sample; the unflushed tail is not.
    assert series.first_sample == 0 and series.gaps == []
    assert series.n_blocks == 300
    np.testing.assert_array_equal(series.samples, np.concatenate([block(k)[1] for k in range(300)]))


def test_mcap_cut_inside_a_chunk_keeps_every_complete_chunk(tmp_path):
    live = tmp_path / "live2"
    writer = BagWriter(live, storage="mcap").open()
    writer.add_topic(TOPIC, WAVEFORM_MSGTYPE)
    sizes = []
    for k in range(600):  # 8 kB each: rosbags closes a chunk at 1 MiB as well
        writer.write_raw(TOPIC, block(k)[0], k)
        if k % 100 == 99:
            writer.flush()
            sizes.append((k + 1, (live / "live2_0.mcap").stat().st_size))
    f = live / "live2_0.mcap"
    data = f.read_bytes()
    writer.abort()
    # Cut 3000 bytes into the sixth flushed chunk: 500 blocks are complete.
    n_ok, end_ok = sizes[4]
    bag = tmp_path / "cut"
    bag.mkdir()
    (bag / "cut.mcap").write_bytes(data[:end_ok + 3000])
    scanned = scan_bag(bag)
    assert not scanned.complete and scanned.dropped_tail_bytes > 0
    assert scanned.counts() == {TOPIC: n_ok}


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_reindex_writes_a_complete_bag_rosbags_reads(tmp_path, storage):
    bag = crashed_bag(tmp_path, storage, n_flushed=120, n_pending=5)
    report = reindex(bag)
    assert report["counts"] == {TOPIC: 120}
    assert (bag / "metadata.yaml").is_file()
    assert (tmp_path / "dead.unindexed").is_dir()   # the original is kept until the user deletes it
    with Reader(bag) as reader:
        assert reader.topics[TOPIC].msgcount == 120
        firsts = [TS.deserialize_cdr(raw, c.msgtype).first_sample for c, _, raw in reader.messages()]
    assert firsts == [k * BLOCK for k in range(120)]
    with warnings.catch_warnings():
        warnings.simplefilter("error")   # a complete bag loads without the fallback
        assert load_waveforms(bag)[TOPIC].n_blocks == 120


def test_loader_fails_loudly_on_an_empty_or_broken_bag(tmp_path):
    empty = tmp_path / "empty"
    with BagWriter(empty) as writer:
        writer.add_topic(TOPIC, WAVEFORM_MSGTYPE)
    with pytest.raises(BagError, match="no message"):
        load_waveforms(empty)
    nothing = tmp_path / "nothing"
    nothing.mkdir()
    with pytest.raises(BagError, match="no .mcap or .db3"):
        load_waveforms(nothing)
    garbage = tmp_path / "garbage"
    garbage.mkdir()
    (garbage / "garbage.db3").write_bytes(b"not a database at all" * 100)
    with pytest.raises(BagError):
        load_waveforms(garbage)
    with pytest.raises(BagError, match="no complete message"):
        reindex(empty)
