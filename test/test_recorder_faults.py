"""The recorder never locks data away, nor loses it silently: SIGKILL, a full disk, a recorder left
behind, and `recorder --reindex`.

A test node publishes a contiguous Waveform stream; the real recorder executable records it.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time
import warnings

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from graph_helpers import start_executable, stop_process, waveform
from piezo_bringup.bagio import load_waveforms
from piezo_bringup.launcher import resolve_executable
from piezo_waveform.ros_glue import WAVEFORM_QOS_DEPTH, waveform_qos
from rosbags.rosbag2 import Reader

from piezo_msgs.msg import Waveform

BLOCK = 1024
FS = 63000.0
CHUNK_S = 1.0   # the recorder's default chunk_s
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

    def stream_until(self, predicate, timeout_s: float) -> bool:
        """Publish at the real-time pace (one block per BLOCK / FS s) until ``predicate()``."""
        deadline = time.monotonic() + timeout_s
        t_next = time.monotonic()
        while time.monotonic() < deadline:
            if predicate():
                return True
            while time.monotonic() >= t_next:
                self.pub.publish(waveform(self.sent * BLOCK, block_samples(self.sent)))
                self.sent += 1
                t_next += BLOCK / FS
            self.t.executor.spin_once(timeout_sec=max(0.0, min(0.005, t_next - time.monotonic())))
        return bool(predicate())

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


class RecorderStatus:
    """The recorder's statuses on /diagnostics: (arrival time here, messages_written, samples_lost)."""

    def __init__(self, test_node):
        self.seen: list[tuple[float, int, int]] = []
        test_node.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 100)

    def _on_diag(self, arr) -> None:
        now = time.monotonic()
        for st in arr.status:
            if st.name.endswith("recorder: recorder"):
                values = {kv.key: kv.value for kv in st.values}
                if "messages_written" in values:
                    self.seen.append((now, int(values["messages_written"]), int(values.get("samples_lost", 0))))

    def written(self) -> int:
        return self.seen[-1][1] if self.seen else 0

    def lost(self) -> int:
        return self.seen[-1][2] if self.seen else 0

    def written_before(self, t: float) -> int:
        """The most messages the recorder said it had written, in a status that reached us before ``t``."""
        return max([n for at, n, _ in self.seen if at <= t], default=0)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_sigkill_mid_stream_loses_at_most_the_last_chunk_and_reindex_repairs(test_node, tmp_path, storage):
    # README: every chunk_s what was written is made crash-proof, so a SIGKILL loses at most what
    # was written in the last chunk_s. The stream runs at the real-time pace while the recorder is
    # killed; every block it reported written at least chunk_s before the kill must be in the bag.
    status = RecorderStatus(test_node)
    proc, bag = start_recorder(tmp_path, storage)
    s = Stream(test_node)
    try:
        s.wait_matched(proc)

        def long_enough() -> bool:   # 150 blocks reported written, that report older than 2 chunk_s
            return any(n >= 150 and time.monotonic() - at > 2 * CHUNK_S for at, n, _ in status.seen)

        assert s.stream_until(long_enough, 120), status.seen[-3:]
        t_kill = time.monotonic()
        os.killpg(proc.pid, signal.SIGKILL)
        sent_at_kill = s.sent
        assert s.stream_until(lambda: s.sent >= sent_at_kill + 20, 30)   # the stream goes on
        assert proc.wait(timeout=10) == -signal.SIGKILL
    finally:
        stop_process(proc)
    on_disk = status.written_before(t_kill - CHUNK_S)
    assert not (bag / "metadata.yaml").exists()
    with pytest.warns(RuntimeWarning, match="recorder --reindex"):
        series = load_waveforms(bag)[TOPIC]
    n = series.n_blocks
    print(f"{storage}: SIGKILL after {sent_at_kill} blocks sent; {status.written_before(t_kill)} reported written, "
          f"{on_disk} of them more than chunk_s ({CHUNK_S:g} s) before the kill; {n} in the bag "
          f"({sent_at_kill - n} lost, the pace gives {CHUNK_S * FS / BLOCK:.0f} blocks per chunk_s)")
    # A contiguous prefix of the stream, sample for sample, holding all that was older than chunk_s.
    assert series.first_sample == 0 and series.gaps == [] and series.duplicates == 0
    assert on_disk >= 150 and on_disk <= n <= sent_at_kill, (on_disk, n, sent_at_kill)
    np.testing.assert_array_equal(series.samples, np.concatenate([block_samples(k) for k in range(n)]))
    # `recorder --reindex BAG`: a complete bag that rosbags (and ros2 bag) open, with the same blocks.
    code, out = reindex_cli(bag)
    assert code == 0, out
    assert f"recorder: reindexed {bag} ({TOPIC}: {n})" in out, out
    with Reader(bag) as reader:
        assert reader.topics[TOPIC].msgcount == n
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert load_waveforms(bag)[TOPIC].n_blocks == n


def test_a_recorder_left_behind_by_more_than_the_history_reports_every_lost_sample(test_node, tmp_path):
    # A stopped (busy) recorder while 1500 blocks go by: the publisher keeps the last
    # WAVEFORM_QOS_DEPTH (1000) for it, the rest never reach it. That loss is data loss: it must be
    # reported (on /diagnostics and on the recorder's output), sample for sample what the bag lacks.
    status = RecorderStatus(test_node)
    proc, bag = start_recorder(tmp_path)
    s = Stream(test_node)
    try:
        s.wait_matched(proc)
        s.send(100)
        assert test_node.spin_until(lambda: status.written() >= 100, 60), status.seen[-3:]
        os.kill(proc.pid, signal.SIGSTOP)
        try:
            s.send(WAVEFORM_QOS_DEPTH + 500)
        finally:
            os.kill(proc.pid, signal.SIGCONT)
        s.send(100)
        # Every block sent is accounted for: written, or reported lost.
        assert test_node.spin_until(lambda: status.written() + status.lost() // BLOCK >= s.sent, 120), \
            (s.sent, status.seen[-3:])
        os.killpg(proc.pid, signal.SIGINT)
        assert test_node.spin_until(lambda: proc.poll() is not None, 30)
    finally:
        stop_process(proc)
    assert proc.returncode == 0
    log = (tmp_path / "recorder.log").read_text(errors="replace")
    series = load_waveforms(bag)[TOPIC]
    missing = sum(n for _, n in series.gaps)
    dds_lost = re.findall(r"messages_lost: \d+ messages on \S+ lost before this node read them \((\d+) so far\)", log)
    print(f"{s.sent} blocks sent, {series.n_blocks} in the bag, {status.lost() // BLOCK} reported lost "
          f"(gaps {series.gaps}); the middleware's own messages_lost: "
          f"{dds_lost[-1] if dds_lost else 0} (where the log shows it)")
    assert series.first_sample == 0 and series.block_first_samples[-1] == (s.sent - 1) * BLOCK
    assert series.gaps and series.gaps[0][0] >= 100 * BLOCK     # lost while it was stopped, not before
    assert missing >= (s.sent - 100 - WAVEFORM_QOS_DEPTH - 100) * BLOCK    # more than the history could keep
    assert status.lost() == missing                                         # /diagnostics: samples_lost
    assert series.n_blocks + missing // BLOCK == s.sent
    assert f"not in the bag: {TOPIC}: {missing}" in log, log[-2000:]        # and the recorder's summary
    for first, n in series.gaps:   # what the bag has is what was sent, sample for sample
        assert first % BLOCK == 0 and n % BLOCK == 0
    have = [int(f) // BLOCK for f in series.block_first_samples]
    got = np.concatenate([series.samples[k * BLOCK:(k + 1) * BLOCK] for k in have])
    np.testing.assert_array_equal(got, np.concatenate([block_samples(k) for k in have]))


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
