"""Faults: a node killed and restarted mid-run, two axes side by side, the recorder stopped
with Ctrl-C (the launcher's stops are in test_safe_stop.py).

Every test starts the real executables (graph_helpers) and checks numbers: sample indices,
block counts, volts.
"""

from __future__ import annotations

import os
import re
import signal
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from fault_helpers import (
    SLEW_V_PER_SAMPLE,
    alive,
    cmdline,
    drive_of,
    firsts_of,
    gap_details,
    statuses,
)
from graph_helpers import graph, start_executable, stop_process
from piezo_bringup.bagio import load_waveforms, waveform_typestore
from piezo_bringup.graph import NodeSpec, default_params_file, positioning_graph
from piezo_bringup.launcher import GraphError, GraphProcesses
from piezo_feedforward.generator import parse_topic_counts
from piezo_waveform.ros_glue import samples_of
from rosbags.rosbag2 import Reader

from piezo_msgs.msg import Waveform

FS = 63000
BLOCK = 1024
START_S = 60.0  # graph start-up on 2 busy cores
WAVEFORM_TOPICS = ("desired_position", "amplifier_input", "drive", "measured_position")


def _assert_all_gone(pids):
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(alive(p) for p in pids):
        time.sleep(0.1)
    left = {p: cmdline(p) for p in pids if alive(p)}
    assert not left, f"processes left behind: {left}"


# --------------------------------------------------------------------------------------
# SIGKILL the feedforward mid-run, restart it: the others see the gap and resume.
# --------------------------------------------------------------------------------------
def test_feedforward_killed_and_restarted_gap_is_reported_and_drive_stays_within_slew(test_node, tmp_path):
    diags = test_node.collect(DiagnosticArray, "/diagnostics", qos=1000)
    drive = test_node.collect(Waveform, "drive")
    measured = test_node.collect(Waveform, "measured_position")
    desired = test_node.collect(Waveform, "desired_position")
    extra = {"desired_position": 1, "drive": 1, "measured_position": 1}
    # Real-time generator (the wall clock goes on while the feedforward is dead, so its
    # blocks of that time are lost: a gap downstream), started on the wall clock.
    overrides = {"trajectory_generator": {"realtime": True, "lead_s": 1.0, "duration_s": 0.0,
                                          "start_sample": -1},
                 "tube_sim": {"hysteresis_enabled": False, "sensor_noise_rms": 0.002}}
    specs = [s for s in positioning_graph(overrides=overrides, extra_subscribers=extra) if s.name != "feedforward"]
    # The generator waits for its desired_position readers: the monitor, this test node
    # and the feedforward that we start ourselves.
    assert dict(next(s for s in specs if s.name == "trajectory_generator").parameters)["wait_for_subscribers"] == 3
    ff_args = ["-r", "__node:=feedforward", "--params-file", str(default_params_file()),
               "-p", "mode:=dc_gain", "-p", "model_file:=table1_voltage", "-p", "wait_for_subscribers:=1"]
    procs = GraphProcesses(specs, "/piezo", [default_params_file()], env=dict(os.environ), log_dir=tmp_path)
    ff = ff2 = None
    try:
        procs.start(test_node.lifecycle())
        ff = start_executable("piezo_feedforward", "feedforward", *ff_args, log_path=tmp_path / "ff1.log")
        assert test_node.spin_until(lambda: len(measured) >= 40, START_S, procs), len(measured)
        # SIGKILL: no clean shutdown, no last block.
        os.killpg(ff.pid, signal.SIGKILL)
        assert ff.wait(timeout=10) == -signal.SIGKILL
        # Drain what was in flight before the kill (the DAQ FIFO still plays its lead): until nothing
        # new came for 0.5 s, at most 5 s (a loaded machine drains slower).
        deadline, seen = time.monotonic() + 5.0, -1
        while len(measured) != seen and time.monotonic() < deadline:
            seen = len(measured)
            test_node.spin_for(0.5)
        n_before = len(measured)
        end_before = measured[-1].first_sample + len(measured[-1].samples)
        test_node.spin_for(0.5)
        assert len(measured) == n_before, "measured_position went on without the feedforward"
        ff2 = start_executable("piezo_feedforward", "feedforward", *ff_args, log_path=tmp_path / "ff2.log")
        assert test_node.spin_until(lambda: len(measured) >= n_before + 40, START_S, procs), len(measured)
        # The monitor's and amplifier's reports may come a little after the first block.
        test_node.spin_until(lambda: gap_details(statuses(diags, "/piezo/amplifier")), 5.0, procs)
        assert ff2.poll() is None
        procs.check_alive()
    finally:
        for p in (ff, ff2):
            if p is not None:
                stop_process(p)
        procs.stop()
    # The ramp reached this node's reader during the stop, maybe after the deactivate's answer: take it.
    test_node.spin_for(1.0)

    firsts = firsts_of(measured)
    assert all(b == a + BLOCK for a, b in zip(firsts[:n_before - 1], firsts[1:n_before])), "gap before the kill"
    after = firsts[n_before:]
    # After the restart the stream settles to contiguous blocks (the first ones may still meet the
    # backlog the new feedforward worked through: late at the DAQ, dropped and counted, below).
    tail = after[-20:]
    assert tail == [tail[0] + i * BLOCK for i in range(len(tail))], "not contiguous after the restart"
    holes = sum((b - a) // BLOCK - 1 for a, b in zip(after, after[1:]))
    # Resumed beyond the gap: the blocks the generator sent while the feedforward was dead
    # (at least 1.5 s of them, 92 blocks) never came.
    assert after[0] >= end_before + int(1.5 * FS) // BLOCK * BLOCK, (end_before, after[0])
    assert (after[0] - firsts[0]) % BLOCK == 0
    # The desired stream itself never broke (the generator was not touched).
    d_firsts = firsts_of(desired)
    assert d_firsts == [d_firsts[0] + i * BLOCK for i in range(len(d_firsts))]
    assert d_firsts[0] == firsts[0]

    # The drive resumes where the restarted feedforward's first block lands. Real time means now:
    # the blocks the new feedforward held until the amplifier matched it arrive after their due time
    # at the DAQ FIFO, which drops them (counted) instead of playing the past, so measured_position
    # may resume a little later than the drive.
    drive_firsts = firsts_of(drive)
    drive_resume = next(f for f in drive_firsts if f >= end_before)
    assert drive_resume <= after[0]
    # /diagnostics: the amplifier and the tube_sim each report exactly the drive's gap ...
    missing = drive_resume - end_before
    for node in ("/piezo/amplifier", "/piezo/tube_sim"):
        gaps = gap_details(statuses(diags, node))
        assert gaps == [(end_before, missing)], (node, gaps, end_before, missing)
    # ... the tube_sim the late blocks it dropped, and the monitor the measured stream's gap.
    late = max([int(kv.value) for st in statuses(diags, "/piezo/tube_sim") for kv in st.values
                if kv.key == "late_dropped"] or [0])
    assert late >= after[0] - drive_resume + holes * BLOCK, (late, after[0] - drive_resume, holes)
    mon = [kv.value for st in statuses(diags, "/piezo/tracking_monitor") for kv in st.values
           if kv.key == "last_measured_gap"]
    assert mon and f"samples {end_before}..{after[0] - 1} never arrived" in mon[0], mon

    # Every measured block is a drive block (same index); the drive is contiguous on each side.
    assert set(firsts) <= set(drive_firsts)
    before = [f for f in drive_firsts if f < end_before]
    resumed = [f for f in drive_firsts if f >= end_before]
    assert before == [before[0] + i * BLOCK for i in range(len(before))]
    assert resumed == [resumed[0] + i * BLOCK for i in range(len(resumed))]
    # The drive: finite everywhere, within the slew limit everywhere including across the gap.
    u = drive_of(drive)
    # Regular blocks, then the ramp to zero of the safe stop (any length): the last drive is 0 V.
    lengths = [len(m.samples) for m in sorted(drive, key=lambda m: m.first_sample)]
    ramp_from = next((i for i, n in enumerate(lengths) if n != BLOCK), len(lengths))
    assert ramp_from >= len(lengths) - 2, lengths[-5:]
    assert u[-1] == 0.0, u[-5:]
    assert np.all(np.isfinite(u))
    steps = np.abs(np.diff(u))
    assert steps.max() <= SLEW_V_PER_SAMPLE * (1 + 1e-9), steps.max()
    # Not vacuous: the drive moves, and on both sides of the gap.
    assert np.ptp(u[: len(before) * BLOCK]) > 1.0 and np.ptp(u[len(before) * BLOCK:]) > 1.0
    assert np.all(np.abs(u) <= 200.0)


# --------------------------------------------------------------------------------------
# A node of GraphProcesses dies: check_alive names it, wait() returns 1, stop() cleans up.
# --------------------------------------------------------------------------------------
def test_graph_processes_detects_a_killed_node_and_stops_every_process(test_node, tmp_path):
    measured = test_node.collect(Waveform, "measured_position")
    overrides = {"trajectory_generator": {"duration_s": 0.0}, "tube_sim": {"hysteresis_enabled": False}}
    with graph(test_node, overrides=overrides, log_dir=tmp_path, extra_subscribers={"measured_position": 1}) as procs:
        assert test_node.spin_until(lambda: len(measured) >= 20, START_S, procs), len(measured)
        assert procs.dead() == {}
        pids = [p.pid for p in procs.procs.values()]
        assert len(pids) == 5
        os.killpg(procs.procs["amplifier"].pid, signal.SIGKILL)
        procs.procs["amplifier"].wait(timeout=10)
        with pytest.raises(GraphError, match=r"node died: amplifier \(exit code -9\)"):
            procs.check_alive()
        assert procs.dead() == {"amplifier": -9}
        assert procs.wait() == 1
        codes = procs.stop()
    assert set(codes) == {"tube_sim", "amplifier", "feedforward", "tracking_monitor", "trajectory_generator"}
    assert codes["amplifier"] == -9
    # The others were stopped by SIGINT and exit cleanly (0), none needed SIGKILL.
    assert {n: c for n, c in codes.items() if n != "amplifier"} == dict.fromkeys(set(codes) - {"amplifier"}, 0)
    _assert_all_gone(pids)


# --------------------------------------------------------------------------------------
# Two axes, two namespaces, at the same time: no cross-talk.
# --------------------------------------------------------------------------------------
def test_two_axes_in_two_namespaces_run_concurrently_without_cross_talk(test_node, tmp_path):
    axes = {"/piezo": dict(f=10.0, a=2.0, frame="axis_x"), "/piezo_y": dict(f=25.0, a=1.0, frame="axis_y")}
    duration_s = 0.4
    n_blocks = -(-int(duration_s * FS) // BLOCK)  # 25
    got = {}
    for ns in axes:
        got[ns] = {t: test_node.collect(Waveform, f"{ns}/{t}") for t in ("desired_position", "amplifier_input",
                                                                          "measured_position")}
    diags = test_node.collect(DiagnosticArray, "/diagnostics", qos=1000)
    extra = {"desired_position": 1, "amplifier_input": 1, "measured_position": 1}

    def overrides(ax):
        return {"trajectory_generator": {"frequency_hz": ax["f"], "amplitude_um": ax["a"], "duration_s": duration_s,
                                         "frame_id": ax["frame"]},
                "tube_sim": {"hysteresis_enabled": False, "sensor_noise_rms": 0.002},
                "tracking_monitor": {"range_um": 2 * ax["a"]}}

    (ns_x, ax_x), (ns_y, ax_y) = axes.items()
    with graph(test_node, overrides=overrides(ax_x), namespace=ns_x, log_dir=tmp_path / "x",
               extra_subscribers=extra) as px, \
         graph(test_node, overrides=overrides(ax_y), namespace=ns_y, log_dir=tmp_path / "y",
               extra_subscribers=extra) as py:
        def done():
            return all(len(got[ns][t]) >= n_blocks for ns in axes for t in got[ns])

        def alive_check():
            px.check_alive()
            py.check_alive()

        deadline = time.monotonic() + 2 * START_S
        while not done() and time.monotonic() < deadline:
            test_node.spin_until(done, 0.5)
            alive_check()
        test_node.spin_for(0.5)  # anything extra (a stray block from the other axis) would show now
        assert done(), {ns: {t: len(v) for t, v in got[ns].items()} for ns in axes}

    expected = [i * BLOCK for i in range(n_blocks)]
    for ns, ax in axes.items():
        for topic, blocks in got[ns].items():
            # Exactly the axis's own blocks: a block from the other axis would be a duplicate
            # first_sample or an extra block.
            assert firsts_of(blocks) == expected, (ns, topic, firsts_of(blocks))
        for topic in ("desired_position", "amplifier_input"):
            assert {b.header.frame_id for b in got[ns][topic]} == {ax["frame"]}, (ns, topic)

    y_d = {ns: drive_of(got[ns]["desired_position"]) for ns in axes}
    y = {ns: drive_of(got[ns]["measured_position"]) for ns in axes}
    steady = slice(int(0.1 * FS), n_blocks * BLOCK)  # after the start transient
    differ = np.sqrt(np.mean((y_d[ns_x][steady] - y_d[ns_y][steady]) ** 2))
    assert differ > 1.0, differ  # the two axes' trajectories really differ (um rms)
    for ns, ax in axes.items():
        assert np.max(np.abs(y_d[ns])) == pytest.approx(ax["a"], rel=0.02)
        own = np.sqrt(np.mean((y[ns][steady] - y_d[ns][steady]) ** 2))
        other = ns_y if ns == ns_x else ns_x
        cross = np.sqrt(np.mean((y[ns][steady] - y_d[other][steady]) ** 2))
        assert own < 0.05 * differ, (ns, own, differ)
        assert cross > 0.5 * differ, (ns, cross, differ)
    # Each axis's diagnostics come from its own namespace's nodes, none report a fault.
    names = {s.name for arr in diags for s in arr.status}
    for ns in axes:
        for node in ("feedforward", "amplifier", "tube_sim", "tracking_monitor"):
            assert f"{ns}/{node}: {node}" in names, (ns, node, sorted(names))
    bad = [(s.name, s.message) for arr in diags for s in arr.status if s.level != DiagnosticStatus.OK
           and not s.message.startswith("saturation_predicted")]
    assert not bad, bad


# --------------------------------------------------------------------------------------
# Recorder stopped with Ctrl-C mid-run: a readable bag with every block before the stop.
# --------------------------------------------------------------------------------------
def _record_and_interrupt(test_node, tmp_path, stall_s=0.0):
    """Run a graph with the recorder, Ctrl-C the recorder mid-run (after ``stall_s`` of it
    being stopped with SIGSTOP, i.e. busy); return (blocks seen before the stop, all seen, bag)."""
    measured = test_node.collect(Waveform, "measured_position")
    bag = tmp_path / "bag"
    overrides = {"trajectory_generator": {"duration_s": 0.0}, "tube_sim": {"hysteresis_enabled": False}}
    with graph(test_node, overrides=overrides, log_dir=tmp_path, with_recorder=True,
               recorder_parameters={"output": str(bag), "topics": list(WAVEFORM_TOPICS)},
               extra_subscribers={"measured_position": 1}) as procs:
        assert test_node.spin_until(lambda: len(measured) >= 100, START_S, procs), len(measured)
        rec = procs.procs["recorder"]
        if stall_s:
            os.kill(rec.pid, signal.SIGSTOP)
            n = len(measured)
            assert test_node.spin_until(lambda: len(measured) >= n + 30, 30.0, procs)
        seen_before_stop = list(measured)
        os.killpg(rec.pid, signal.SIGINT)
        if stall_s:
            os.kill(rec.pid, signal.SIGCONT)
        # Keep this node spinning while the recorder closes (its own queue must not overflow).
        assert test_node.spin_until(lambda: rec.poll() is not None, 20.0)
        assert rec.returncode == 0
        # The graph goes on without the recorder.
        n_at_stop = len(measured)
        assert test_node.spin_until(lambda: len(measured) >= n_at_stop + 20, 30.0)
        # A node that exited with 0 makes wait() return 0.
        assert procs.dead() == {"recorder": 0}
        assert procs.wait() == 0
    assert (bag / "metadata.yaml").is_file()
    return seen_before_stop, list(measured), bag


def reported_lost(log: str) -> dict[str, int]:
    """Samples per topic the recorder said never reached it (its closing summary), {} for none."""
    m = re.search(r"samples that never reached the recorder, not in the bag: (.*)", log)
    return {t: int(n) for t, n in re.findall(r"(\S+): (\d+)", m.group(1))} if m else {}


def test_recorder_interrupted_mid_run_leaves_a_readable_contiguous_bag(test_node, tmp_path):
    # In batch mode the generator runs up to max_blocks_ahead (512) blocks ahead of the measured
    # stream, and nothing paces it to the recorder: a recorder starved of CPU (a loaded CI machine)
    # can fall more than the QoS depth (1000 blocks) behind on desired_position and lose blocks
    # from the middle of the bag. The design promises that such a loss is reported, exactly: every
    # hole in the bag is one the recorder reported, and what the bag has is what was published.
    seen_before_stop, measured, bag = _record_and_interrupt(test_node, tmp_path)
    topic = "/piezo/measured_position"
    log = (tmp_path / "recorder.log").read_text(errors="replace")
    lost = reported_lost(log)
    series = load_waveforms(bag)
    assert sorted(series) == sorted(f"/piezo/{t}" for t in WAVEFORM_TOPICS)
    for name, s in series.items():  # every stream of the bag starts at 0, its holes are the reported ones
        missing = sum(n for _, n in s.gaps)
        assert s.first_sample == 0 and s.duplicates == 0, name
        assert missing == lost.get(name, 0), (name, s.gaps, lost)
        assert s.n_blocks + missing // BLOCK == s.block_first_samples[-1] // BLOCK + 1, name
        assert all(f % BLOCK == 0 for f in s.block_first_samples), name
        assert s.n_blocks >= 50, (name, s.n_blocks)  # it recorded the run, not just its start
        assert np.count_nonzero(~np.isfinite(s.samples)) == missing, name   # NaN only where nothing came
    print(f"bag: {', '.join(f'{t}: {s.n_blocks} blocks' for t, s in sorted(series.items()))}; "
          f"reported lost (samples): {lost or 'none'}")
    s = series[topic]
    assert seen_before_stop[0].first_sample == 0
    n_bag = s.n_blocks
    # Sample for sample what was published (this node's copies, as far as both go).
    mine = {int(m.first_sample): samples_of(m) for m in measured}
    recorded = [int(f) for f in s.block_first_samples]
    both = [f for f in recorded if f in mine]
    assert len(both) >= min(n_bag, len(measured)) - lost.get(topic, 0) // BLOCK, (len(both), n_bag, len(measured))
    for f in both:
        np.testing.assert_array_equal(s.samples[f:f + BLOCK], mine[f])
    # rosbags' own Reader: the type, the count, the blocks in order.
    typestore = waveform_typestore()
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        assert [c.msgtype for c in conns] == ["piezo_msgs/msg/Waveform"]
        assert reader.topics[topic].msgcount == n_bag
        firsts = [int(typestore.deserialize_cdr(raw, c.msgtype).first_sample)
                  for c, _, raw in reader.messages(connections=conns)]
    assert firsts == recorded and firsts == sorted(firsts)
    # The per-topic summary on the recorder's output matches the bag.
    summary = ", ".join(f"{t}: {series[t].n_blocks}" for t in sorted(series))
    assert f"recorder: closed {bag.resolve()} ({summary})" in log, log[-2000:]


def test_recorder_interrupted_while_behind_keeps_every_block_published_before_the_stop(test_node, tmp_path):

    # The recorder is made busy (SIGSTOP) for 30 blocks, then Ctrl-C: those 30 blocks were
    # published (this node has them) before the stop, and must be in the bag.
    seen_before_stop, _, bag = _record_and_interrupt(test_node, tmp_path, stall_s=1.0)
    series = load_waveforms(bag)
    lost = reported_lost((tmp_path / "recorder.log").read_text(errors="replace"))
    got = {name: s.n_blocks + lost.get(name, 0) // BLOCK for name, s in series.items()}
    for name, s in series.items():
        assert s.first_sample == 0 and sum(n for _, n in s.gaps) == lost.get(name, 0), (name, s.gaps, lost)
    # Every block published before the stop is in the bag, or reported lost.
    assert all(n >= len(seen_before_stop) for n in got.values()), (len(seen_before_stop), got)


def _waits(**kw):
    return {s.name: s.parameters.get("wait_for_subscribers") for s in positioning_graph(**kw)}


def test_recorder_of_every_waveform_topic_is_waited_for_on_each():
    assert _waits(with_recorder=True) == {"tube_sim": 3, "amplifier": 2, "feedforward": 2, "tracking_monitor": None,
                                          "recorder": None, "trajectory_generator": 3}


def test_recorder_of_some_topics_is_waited_for_only_on_those_topics():
    got = _waits(with_recorder=True, recorder_parameters={"topics": ["measured_position"]})
    assert got == {"tube_sim": 3, "amplifier": 1, "feedforward": 1, "tracking_monitor": None,
                   "recorder": None, "trajectory_generator": 2}


def test_generator_waits_for_the_chains_own_readers_not_for_a_probe_or_recorder():
    # A probe (or recorder) on amplifier_input and drive subscribes before the managed amplifier
    # and simulator are active; the generator's clock must not start on its subscription.
    specs = {s.name: s.parameters for s in positioning_graph(
        with_recorder=True, extra_subscribers={"amplifier_input": 1, "drive": 1})}
    assert specs["trajectory_generator"]["wait_for_topics"] == ["amplifier_input:3", "drive:3"]
    plain = {s.name: s.parameters for s in positioning_graph()}
    assert plain["trajectory_generator"]["wait_for_topics"] == ["amplifier_input:1", "drive:1"]


def test_wait_for_topics_entries_parse_and_refuse_with_a_reason():

    assert parse_topic_counts(["amplifier_input", "drive:3", "", " /ns/x:2 "]) == [
        ("amplifier_input", 1), ("drive", 3), ("/ns/x", 2)]
    with pytest.raises(ValueError, match="expected 'topic' or 'topic:N'"):
        parse_topic_counts(["drive:two"])
    with pytest.raises(ValueError, match="N must be >= 1"):
        parse_topic_counts(["drive:0"])


# --------------------------------------------------------------------------------------
# An axis named "y": the launcher's per-node params file must keep it a string.
# --------------------------------------------------------------------------------------
def test_string_parameter_y_survives_the_launchers_params_file(test_node, tmp_path):

    desired = test_node.collect(Waveform, "desired_position")
    spec = NodeSpec("piezo_feedforward", "trajectory_generator", "trajectory_generator",
                    {"frame_id": "y", "duration_s": 4 * BLOCK / FS, "wait_for_subscribers": 1,
                     "wait_for_topics": ["desired_position"]})
    with GraphProcesses([spec], "/piezo", [default_params_file()], env=dict(os.environ), log_dir=tmp_path) as procs:
        procs.start()
        assert test_node.spin_until(lambda: len(desired) >= 4, START_S, procs), len(desired)
    assert firsts_of(desired) == [0, BLOCK, 2 * BLOCK, 3 * BLOCK]
    assert {m.header.frame_id for m in desired} == {"y"}
