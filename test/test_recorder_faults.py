"""The recorder never locks data away: SIGKILL, a full disk, and `recorder --reindex`.

A test node publishes a contiguous Waveform stream; the real recorder executable records it.
"""

from __future__ import annotations

import os
import signal
import subprocess
import warnings

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from graph_helpers import start_executable, stop_process, waveform
from piezo_bringup.bagio import load_waveforms
from piezo_bringup.launcher import resolve_executable
from piezo_waveform.ros_glue import waveform_qos
from rosbags.rosbag2 import Reader

from piezo_msgs.msg import Waveform

BLOCK = 1024
TOPIC = "/piezo/measured_position"


def block_samples(k: int) -> np.ndarray:
    return np.sin(np.arange(k * BLOCK, (k + 1) * BLOCK) / 500.0)


class Stream:
    """The test node publishing measured_position blocks 0, 1, 2, ... at a steady pace."""

    def __init__(self, test_node):
        self.t = test_node
        self.pub = test_node.node.create_publisher(Waveform, "measured_position", waveform_qos())
        self.sent = 0

    def wait_matched(self, proc) -> None:
        assert self.t.spin_until(lambda: self.pub.get_subscription_count() >= 1 or proc.poll() is not None, 60)
        assert proc.poll() is None, "recorder exited before it subscribed"

    def send(self, n: int, per_spin: int = 4) -> None:
        for _ in range(n):
            self.pub.publish(waveform(self.sent * BLOCK, block_samples(self.sent)))
            self.sent += 1
            if self.sent % per_spin == 0:
                self.t.spin_for(0.005)


def reindex_cli(bag) -> tuple[int, str]:
    """``recorder --reindex BAG`` as a user types it (``ros2 run piezo_bringup recorder --reindex BAG``)."""
    proc = subprocess.run([str(resolve_executable("piezo_bringup", "recorder")), "--reindex", str(bag)],
                          capture_output=True, text=True, timeout=120)
    return proc.returncode, proc.stdout + proc.stderr


def start_recorder(tmp_path, storage="mcap", output=None):
    out = output or tmp_path / "bag"
    proc = start_executable("piezo_bringup", "recorder", "-p", f"output:={out}", "-p", "topics:=[measured_position]",
                            "-p", f"storage:={storage}", log_path=tmp_path / "recorder.log")
    return proc, out


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_sigkill_loses_at_most_the_last_second_and_reindex_repairs(test_node, tmp_path, storage):
    proc, bag = start_recorder(tmp_path, storage)
    try:
        s = Stream(test_node)
        s.wait_matched(proc)
        s.send(400)                 # 3.3 MB of samples
        test_node.spin_for(2.5)     # > chunk_s: the recorder has put all of it on disk by now
        os.killpg(proc.pid, signal.SIGKILL)
        assert proc.wait(timeout=10) == -signal.SIGKILL
    finally:
        stop_process(proc)
    assert not (bag / "metadata.yaml").exists()
    with pytest.warns(RuntimeWarning, match="recorder --reindex"):
        series = load_waveforms(bag)[TOPIC]
    assert series.first_sample == 0 and series.gaps == [] and series.n_blocks == s.sent == 400
    np.testing.assert_array_equal(series.samples, np.concatenate([block_samples(k) for k in range(400)]))
    # `recorder --reindex BAG`: a complete bag that rosbags (and ros2 bag) open.
    code, out = reindex_cli(bag)
    assert code == 0, out
    assert f"recorder: reindexed {bag} ({TOPIC}: 400)" in out, out
    with Reader(bag) as reader:
        assert reader.topics[TOPIC].msgcount == 400
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert load_waveforms(bag)[TOPIC].n_blocks == 400


def test_reindex_of_nothing_says_so(tmp_path):
    (tmp_path / "empty").mkdir()
    code, out = reindex_cli(tmp_path / "empty")
    assert code == 1 and "no .mcap or .db3 storage file" in out, out


@pytest.mark.skipif(os.geteuid() != 0, reason="mounting a small tmpfs (the full disk) needs root")
def test_full_disk_is_an_error_a_clean_stop_and_a_readable_bag(test_node, tmp_path):
    mnt = tmp_path / "small_disk"
    mnt.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(mnt)], check=True)
    try:
        diags = test_node.collect(DiagnosticArray, "/diagnostics", qos=100)
        proc, bag = start_recorder(tmp_path, output=mnt / "bag")
        try:
            s = Stream(test_node)
            s.wait_matched(proc)
            while proc.poll() is None and s.sent < 2000:   # 16 MB: the 3 MB disk fills long before
                s.send(20)
            assert test_node.spin_until(lambda: proc.poll() is not None, 30)
        finally:
            stop_process(proc)
        log = (tmp_path / "recorder.log").read_text(errors="replace")
        assert proc.returncode == 4, log[-2000:]
        assert "Traceback" not in log, log[-3000:]
        assert "recording stopped: No space left on device" in log and "recorder --reindex" in log, log[-2000:]
        errors = [st for arr in diags for st in arr.status
                  if st.name.endswith("recorder: recorder") and st.level == DiagnosticStatus.ERROR]
        assert errors and errors[0].message.startswith("disk_full: No space left on device"), \
            [st.message for arr in diags for st in arr.status]
        # What was written before the disk filled is readable: a contiguous prefix of the stream.
        with pytest.warns(RuntimeWarning):
            series = load_waveforms(bag)[TOPIC]
        n = series.n_blocks
        assert series.first_sample == 0 and series.gaps == [] and 100 <= n < s.sent
        np.testing.assert_array_equal(series.samples, np.concatenate([block_samples(k) for k in range(n)]))
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)
