"""Off the happy path (issue 12): lifecycle misuse, poisoned state, lost sync, unreported loss, a second graph.

Each test starts the real executables and talks to them over topics and services only. The
recorder's faults are in test_recorder_faults.py, the safe stop in test_safe_stop.py.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from fault_helpers import statuses
from graph_helpers import graph, run_spinning, start_executable, stop_process, waveform
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
from piezo_bringup.launcher import resolve_executable
from piezo_waveform.ros_glue import latched_qos, samples_of, waveform_qos
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters

from piezo_msgs.msg import TrackingReport, TrajectoryInfo, Waveform

FS = 63000.0
BLOCK = 1024
T = Transition


def change(test_node, fqn: str, transition_id: int = 0, label: str = "") -> bool:
    req = ChangeState.Request()
    req.transition = Transition(id=transition_id, label=label)
    return bool(test_node.lifecycle()._call(ChangeState, f"{fqn}/change_state", req, 30.0).success)


def state(test_node, fqn: str) -> str:
    return test_node.lifecycle().state(fqn, 30.0)


def count(diags, node: str, key: str) -> int:
    values = [int(kv.value) for st in statuses(diags, node) for kv in st.values if kv.key == key]
    return max(values or [0])


# ---------------------------------------------------------------------------------------------
# 1. Invalid lifecycle requests over the raw change_state service: refused, the node stays.
# ---------------------------------------------------------------------------------------------
# (state, transitions that are not available there): configure twice, activate twice, deactivate
# when inactive, cleanup while active, configure after shutdown, and ids/labels that do not exist.
INVALID = {
    "unconfigured": [T.TRANSITION_ACTIVATE, T.TRANSITION_DEACTIVATE, T.TRANSITION_CLEANUP,
                     T.TRANSITION_ACTIVE_SHUTDOWN, 99],
    "inactive": [T.TRANSITION_CONFIGURE, T.TRANSITION_DEACTIVATE, T.TRANSITION_UNCONFIGURED_SHUTDOWN],
    "active": [T.TRANSITION_ACTIVATE, T.TRANSITION_CONFIGURE, T.TRANSITION_CLEANUP],
    "finalized": [T.TRANSITION_CONFIGURE, T.TRANSITION_ACTIVATE, T.TRANSITION_CLEANUP],
}


@pytest.mark.parametrize(("package", "executable"), [("piezo_charge_amp", "amplifier"),
                                                     ("piezo_plant_sim", "tube_sim")])
def test_every_invalid_transition_is_refused_and_the_node_stays_where_it_is(test_node, tmp_path, package,
                                                                           executable):
    fqn = f"/piezo/{executable}"
    diags = test_node.collect(DiagnosticArray, "/diagnostics", qos=100)
    proc = start_executable(package, executable, "-p", "wait_for_subscribers:=0", log_path=tmp_path / "node.log")
    refused = 0
    try:
        path = [("unconfigured", None), ("inactive", T.TRANSITION_CONFIGURE), ("active", T.TRANSITION_ACTIVATE)]
        for where, step in path:
            if step is not None:
                assert change(test_node, fqn, step)
            assert state(test_node, fqn) == where
            for bad in INVALID[where]:
                assert not change(test_node, fqn, bad), (where, bad)
                refused += 1
                assert proc.poll() is None, f"{executable} died on transition {bad} in {where}"
                assert state(test_node, fqn) == where
            assert not change(test_node, fqn, label="bogus")
            refused += 1
        # Back down, then shut down: a finalized node refuses everything and stays up until stopped.
        assert change(test_node, fqn, T.TRANSITION_DEACTIVATE)
        assert change(test_node, fqn, T.TRANSITION_CLEANUP)
        assert change(test_node, fqn, T.TRANSITION_UNCONFIGURED_SHUTDOWN)
        assert state(test_node, fqn) == "finalized"
        for bad in INVALID["finalized"]:
            assert not change(test_node, fqn, bad)
            refused += 1
            assert proc.poll() is None and state(test_node, fqn) == "finalized"
        assert test_node.spin_until(lambda: count(diags, fqn, "lifecycle_refused") >= refused, 10)
        assert count(diags, fqn, "lifecycle_refused") == refused
        log = (tmp_path / "node.log").read_text(errors="replace")
        assert "transition 'configure' is not available in state 'inactive'" in log, log[-2000:]
        assert "Traceback" not in log, log[-3000:]
    finally:
        stop_process(proc)
    assert proc.returncode == 0


def test_amplifier_takes_parameter_changes_again_after_cleanup(test_node, tmp_path):

    fqn = "/piezo/amplifier"
    proc = start_executable("piezo_charge_amp", "amplifier", log_path=tmp_path / "amp.log")

    def set_limit(v):
        req = SetParameters.Request(parameters=[Parameter(name="output_voltage_limit_v", value=ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE, double_value=v))])
        return test_node.lifecycle()._call(SetParameters, f"{fqn}/set_parameters", req, 30.0).results[0]

    try:
        assert change(test_node, fqn, T.TRANSITION_CONFIGURE)
        res = set_limit(150.0)
        assert not res.successful and "unconfigured" in res.reason
        assert change(test_node, fqn, T.TRANSITION_CLEANUP)
        assert set_limit(150.0).successful
    finally:
        stop_process(proc)


# ---------------------------------------------------------------------------------------------
# 2. One huge finite drive block does not poison tube_sim: clamped, reported, recovered.
# ---------------------------------------------------------------------------------------------
def test_huge_finite_drive_is_clamped_reported_and_the_simulator_recovers(test_node, tmp_path):
    fqn = "/piezo/tube_sim"
    diags = test_node.collect(DiagnosticArray, "/diagnostics", qos=100)
    measured = test_node.collect(Waveform, "measured_position")
    proc = start_executable("piezo_plant_sim", "tube_sim", "-p", "hysteresis_enabled:=false",
                            "-p", "sensor_noise_rms:=0.0", "-p", "wait_for_subscribers:=1",
                            log_path=tmp_path / "tube_sim.log")
    pub = test_node.node.create_publisher(Waveform, "drive", waveform_qos())
    try:
        test_node.lifecycle().activate(fqn, 60.0)
        assert test_node.spin_until(lambda: pub.get_subscription_count() >= 1, 30)
        for k in range(60):
            x = np.full(BLOCK, 1e300) if k == 10 else np.full(BLOCK, 100.0)
            pub.publish(waveform(k * BLOCK, x, FS, "voltage", "V"))
            test_node.spin_for(0.005)
        assert test_node.spin_until(lambda: len(measured) >= 60, 30), len(measured)
        assert test_node.spin_until(lambda: count(diags, fqn, "drive_clamped") >= BLOCK, 10)
    finally:
        stop_process(proc)
    y = np.concatenate([samples_of(m) for m in measured])
    settled = float(np.mean(y[9 * BLOCK:10 * BLOCK]))         # 100 V steady before the bad block
    assert 1.0 < settled < 2.0, settled                           # 100 V x 0.015 um/V (Table 1 / 20 V/V)
    assert np.max(np.abs(y[10 * BLOCK:12 * BLOCK] - settled)) > 1.0   # the clamped 1000 V really went in
    # Back at the 100 V steady state 50 blocks (0.8 s) later, to the ADC's resolution (0.3 nm).
    np.testing.assert_allclose(y[-BLOCK:], settled, atol=1e-3)
    assert count(diags, fqn, "drive_clamped") == BLOCK


# ---------------------------------------------------------------------------------------------
# 3a. One far-ahead measured block: the monitor resynchronises (no "missing" for ever).
# ---------------------------------------------------------------------------------------------
def test_monitor_resynchronises_after_a_far_ahead_measured_block(test_node, tmp_path):
    reports = test_node.collect(TrackingReport, "tracking")
    diags = test_node.collect(DiagnosticArray, "/diagnostics", qos=100)
    info_pub = test_node.node.create_publisher(TrajectoryInfo, "trajectory", latched_qos())
    desired_pub = test_node.node.create_publisher(Waveform, "desired_position", waveform_qos())
    measured_pub = test_node.node.create_publisher(Waveform, "measured_position", waveform_qos())
    period = 2520  # 25 Hz
    info_pub.publish(TrajectoryInfo(kind="sine", sample_rate=FS, frequency_hz=25.0, period_samples=period,
                                    first_sample=0, transition_samples=0, amplitude_um=2.0, offset_um=0.0))
    proc = start_executable("piezo_bringup", "tracking_monitor", "-p", "discard_periods:=0",
                            log_path=tmp_path / "monitor.log")
    try:
        assert test_node.spin_until(lambda: desired_pub.get_subscription_count() >= 1
                                    and measured_pub.get_subscription_count() >= 1, 30)
        test_node.spin_for(0.5)
        n_blocks = 160
        for k in range(n_blocks):
            y = 2.0 * np.sin(2 * np.pi * np.arange(k * BLOCK, (k + 1) * BLOCK) / period)
            desired_pub.publish(waveform(k * BLOCK, y))
            measured_pub.publish(waveform(10**12 if k == 40 else k * BLOCK, y))   # one bogus index
            test_node.spin_for(0.003)
        assert test_node.spin_until(lambda: reports and reports[-1].first_sample > 140 * BLOCK, 30), \
            [r.first_sample for r in reports][-5:]
    finally:
        stop_process(proc)
    late = [r for r in reports if r.first_sample > 60 * BLOCK]
    assert len(late) >= 5
    for r in late:   # tracking is perfect and nothing is missing once it has resynchronised
        assert r.samples_missing == 0 and r.samples_compared > 0, (r.first_sample, r.samples_missing)
        assert r.rms_error_percent < 1e-9
    kinds = {kv.key for st in statuses(diags, "/piezo/tracking_monitor") for kv in st.values}
    assert "measured_gap" in kinds and "measured_restart" in kinds, kinds


# ---------------------------------------------------------------------------------------------
# 3b. Batch flow control: one measured block with a bogus index does not start a runaway.
# ---------------------------------------------------------------------------------------------
def generator_statuses(diags) -> list[tuple[int, int]]:
    """(blocks_sent, measured_ignored) of every trajectory_generator status, in arrival order."""
    out = []
    for st in statuses(diags, "/piezo/trajectory_generator"):
        values = {kv.key: kv.value for kv in st.values}
        if "blocks_sent" in values:
            out.append((int(values["blocks_sent"]), int(values.get("measured_ignored", 0))))
    return out


def test_generator_flow_control_ignores_a_bogus_measured_block(test_node, tmp_path):
    # Counted by the generator itself (blocks_sent on /diagnostics, a status at least every second):
    # "it sends no more" is two further statuses with the same count, not a quiet spell of our own.
    desired = test_node.collect(Waveform, "desired_position")
    diags = test_node.collect(DiagnosticArray, "/diagnostics", qos=100)
    measured_pub = test_node.node.create_publisher(Waveform, "measured_position", waveform_qos())
    ahead = 8
    proc = start_executable("piezo_feedforward", "trajectory_generator", "-p", f"max_blocks_ahead:={ahead}",
                            "-p", "wait_for_subscribers:=1", "-p", "wait_for_topics:=['desired_position']",
                            log_path=tmp_path / "generator.log")

    def settles_at(sent: int, ignored: int = 0) -> list[int]:
        """Wait for a status with ``sent`` blocks (and ``ignored``), then two more; their counts."""
        def ready():
            st = generator_statuses(diags)
            k = next((i for i, (b, g) in enumerate(st) if b >= sent and g >= ignored), None)
            return k is not None and len(st) >= k + 3 and len(desired) >= sent
        assert test_node.spin_until(ready, 60), (generator_statuses(diags)[-3:], len(desired))
        st = generator_statuses(diags)
        k = next(i for i, (b, g) in enumerate(st) if b >= sent and g >= ignored)
        return [b for b, _ in st[k:]]

    try:
        assert settles_at(ahead) == [ahead] * len(settles_at(ahead))   # the window is full: it waits
        assert len(desired) == ahead
        for k in range(4):                      # credit four blocks, then a bogus one far ahead
            measured_pub.publish(waveform(k * BLOCK, np.zeros(BLOCK)))
        measured_pub.publish(waveform(10**15, np.zeros(BLOCK)))
        after = settles_at(ahead + 4, ignored=1)
        assert after == [ahead + 4] * len(after), after   # exactly the credited ones, no runaway
        assert len(desired) == ahead + 4, len(desired)
        measured_pub.publish(waveform(4 * BLOCK, np.zeros(BLOCK)))   # the real stream goes on
        after = settles_at(ahead + 5, ignored=1)
        assert after == [ahead + 5] * len(after), after
        assert len(desired) == ahead + 5
        assert count(diags, "/piezo/trajectory_generator", "measured_ignored") == 1
    finally:
        stop_process(proc)
    assert [m.first_sample for m in desired] == [k * BLOCK for k in range(ahead + 5)]


# ---------------------------------------------------------------------------------------------
# 3c. Real time means now: after a 3 s stall the graph returns to its clock offset and its lead.
# ---------------------------------------------------------------------------------------------
def test_after_a_stall_the_real_time_graph_returns_to_its_lead(test_node, tmp_path):
    # (publish time, first_sample) of each measured block: tube_sim stamps it when its DAQ clock puts
    # the block out, so stamp - index / fs is the clock's offset, constant while nothing plays late.
    arrivals: list[tuple[float, int]] = []
    test_node.node.create_subscription(
        Waveform, "measured_position",
        lambda m: arrivals.append((m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec, m.first_sample)),
        waveform_qos())
    diags = test_node.collect(DiagnosticArray, "/diagnostics", qos=1000)
    tube = "/piezo/tube_sim"

    def leads(t0, t1):   # tube_sim's measured lead of the queued stream over its clock [ms]
        arrays = [a for a in diags if t0 <= a.header.stamp.sec + 1e-9 * a.header.stamp.nanosec <= t1]
        return [float(kv.value) for st in statuses(arrays, tube) for kv in st.values if kv.key == "lead_ms"]

    overrides = {"trajectory_generator": {"duration_s": 0.0}, "tube_sim": {"hysteresis_enabled": False}}
    with graph(test_node, overrides=overrides, realtime=True, log_dir=tmp_path,
               extra_subscribers={"measured_position": 1}) as procs:
        assert test_node.spin_until(lambda: len(arrivals) >= 120, 60, procs), len(arrivals)

        def offsets(since):   # sample-clock time minus wall time of each block since ``since`` [s]
            return np.array([first / FS - t for t, first in arrivals if t >= since])

        before = np.median(offsets(time.time() - 1.0))
        t_stall = time.time()
        ff = procs.procs["feedforward"]
        os.killpg(ff.pid, signal.SIGSTOP)
        test_node.spin_for(3.0)                  # the stall itself (the behaviour under test)
        os.killpg(ff.pid, signal.SIGCONT)
        t_cont = time.time()

        def recovered() -> bool:   # the last second's blocks on the old offset, the lead back
            now = time.time()
            recent = np.array([first / FS - t for t, first in arrivals if now - 1.0 <= t <= now])
            lead = leads(t_cont + 1.0, now)
            return (now > t_cont + 1.0 and len(recent) >= 30 and abs(np.median(recent) - before) < 3 * BLOCK / FS
                    and bool(lead) and abs(lead[-1] - lead_before[-1]) < 3e3 * BLOCK / FS)

        lead_before = leads(t_stall - 1.0, t_stall)
        assert lead_before
        # Waited for, with a generous deadline: how fast it got back is `make bench`'s (stall trial).
        assert test_node.spin_until(recovered, 60, procs), (lead_before[-3:], leads(t_cont, time.time())[-3:])
        procs.check_alive()
        t_end = time.time()
    # Some seconds after the stall the DAQ clock is where it was (it never waited for the stream and
    # never replays the past): the same offset to within a tick. How fast it got back is measured
    # by `make bench` (stall trial), not asserted here. The stamp is taken when tube_sim publishes, so
    # a block it put out while its process waited for a core carries a later stamp: the median of a
    # second's blocks is the clock's offset, a shifted clock shifts all of them (a re-anchor: seconds).
    after = np.array([first / FS - t for t, first in arrivals if t_end - 1.0 <= t <= t_end])
    assert len(after) >= 30, len(after)
    assert abs(np.median(after) - before) < 3 * BLOCK / FS, (before, after.min(), np.median(after), after.max())
    assert count(diags, tube, "underrun") >= 1
    assert count(diags, tube, "late_dropped") >= 1 or count(diags, "/piezo/trajectory_generator", "skipped_ahead")
    lead_after = leads(t_end - 1.0, t_end)
    assert lead_before and lead_after
    # Back at the lead it had before the stall (at least the generator's lead_s of 250 ms).
    assert lead_before[-1] > 200.0 and abs(lead_after[-1] - lead_before[-1]) < 3e3 * BLOCK / FS, \
        (lead_before[-3:], lead_after[-3:])


# ---------------------------------------------------------------------------------------------
# 3d. A 2^20-sample drive block in real time: output goes on, the oddity is reported.
# ---------------------------------------------------------------------------------------------
def _after_restart(measured) -> int:
    """How far the re-anchored output has come, in blocks from the last block 41 on (0 before it)."""
    f = [int(m.first_sample) // BLOCK for m in measured]
    if 41 not in f:
        return 0
    return f[-1] - 41 + 1


def test_a_huge_real_time_block_does_not_silence_the_output(test_node, tmp_path):
    # Block 40 has 2^20 samples (max_block_samples: accepted), so the stream's expected position
    # jumps 2^20 samples ahead; the regular block 41 that follows lies 2^20 - 1024 samples behind
    # it, more than resync_samples (2^16): the sequencer calls it a producer restart, whatever the
    # load, and tube_sim re-anchors its DAQ clock on it (a prefill, then from block 41 on). How much
    # of the huge block plays first, and how much is late (it takes a while to arrive), depends on
    # timing; the order of what plays and the counts that explain it do not.
    fqn = "/piezo/tube_sim"
    measured = test_node.collect(Waveform, "measured_position")
    diags: list = []
    at_restart: list[int] = []   # how many measured blocks had arrived when the restart was reported

    def on_diag(arr):
        diags.append(arr)
        if not at_restart and count([arr], fqn, "restart"):
            at_restart.append(len(measured))

    test_node.node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 100)
    proc = start_executable("piezo_plant_sim", "tube_sim", "-p", "realtime:=true", "-p", "hysteresis_enabled:=false",
                            "-p", "sensor_noise_rms:=0.0", "-p", "wait_for_subscribers:=1",
                            log_path=tmp_path / "tube_sim.log")
    pub = test_node.node.create_publisher(Waveform, "drive", waveform_qos())
    try:
        test_node.lifecycle().activate(fqn, 60.0)
        assert test_node.spin_until(lambda: pub.get_subscription_count() >= 1, 30)
        nxt = 0
        t_next = time.monotonic()
        end = time.monotonic() + 120.0
        # A producer at real-time pace, 4 blocks ahead, until 100 measured blocks came after the restart.
        while not (at_restart and _after_restart(measured) >= 100) and time.monotonic() < end:
            while time.monotonic() >= t_next - 4 * BLOCK / FS:
                n = (1 << 20) if nxt == 40 * BLOCK else BLOCK
                pub.publish(waveform(nxt, np.full(n, 10.0), FS, "voltage", "V"))
                nxt += BLOCK
                t_next += BLOCK / FS
            test_node.executor.spin_once(timeout_sec=0.005)
        assert at_restart, "no restart reported"
    finally:
        stop_process(proc)
    f = [int(m.first_sample) // BLOCK for m in measured]
    kinds = {kv.key: kv.value for st in statuses(diags, fqn) for kv in st.values if not kv.key.startswith("last_")}
    late = count(diags, fqn, "late_dropped")
    restart = len(f) - 1 - f[::-1].index(41)    # the re-anchored clock starts at block 41 ...
    before, played, after = [b for b in f[:restart] if b < 40], [b for b in f[:restart] if b >= 40], f[restart:]
    print(f"sent up to block {nxt // BLOCK - 1}; measured: {len(before)} blocks before the huge one, "
          f"{played[:1]}..{played[-1:]} of it, then {after[:3]}..{after[-1]}; tube_sim counts {kinds}")
    assert f[:restart] == sorted(set(f[:restart]))   # in order, never the past, until the re-anchor
    assert played == list(range(played[0], played[0] + len(played))) if played else True, played
    assert all(b < 40 + 1024 for b in played)       # (what played of the huge block: at its own indices)
    # ... and the output goes on from there, in order, 100 blocks and more.
    assert after == sorted(set(after)) and after[-1] >= 41 + 99, after[:5]
    # Every sample of the old stream (blocks 0-39 and the huge one) that did not play is counted: late
    # (never played late), or dropped from the FIFO at the re-anchor (restart_discarded). Under load block
    # 39 was still queued then: a CI run found it dropped and, before tube_sim counted the drop, in no count.
    # (An underrun's held output is measured too, so what played lies between the two bounds.)
    discarded, held = count(diags, fqn, "restart_discarded"), count(diags, fqn, "underrun_samples")
    missing = 40 * BLOCK + (1 << 20) - sum(len(m.samples) for m in measured[:restart])
    assert discarded <= missing + held and missing <= late + discarded, \
        (missing, held, late, discarded, len(before), played[:1], kinds)
    # The oddity is reported: one restart of the stream, one re-anchored clock.
    assert count(diags, fqn, "restart") == 1 and count(diags, fqn, "clock_reanchored") == 1, kinds


# ---------------------------------------------------------------------------------------------
# 4. A flood of small blocks: every block is processed or its loss reported.
# ---------------------------------------------------------------------------------------------
def test_every_block_of_a_flood_is_processed_or_reported_lost(test_node, tmp_path):
    fqn = "/piezo/amplifier"
    n, size = 5000, 16
    # This node's own drive reader must not overflow (it does not spin during the flood): deep
    # enough for every block, so that `processed` counts the amplifier's output, not our losses.
    drive = test_node.collect(Waveform, "drive", qos=waveform_qos(4 * n))
    diags = test_node.collect(DiagnosticArray, "/diagnostics", qos=1000)
    proc = start_executable("piezo_charge_amp", "amplifier", "-p", "wait_for_subscribers:=1",
                            log_path=tmp_path / "amp.log")
    pub = test_node.node.create_publisher(Waveform, "amplifier_input", waveform_qos())

    def processed() -> set:
        return {m.first_sample for m in drive if len(m.samples) == size}

    try:
        test_node.lifecycle().activate(fqn, 60.0)
        assert test_node.spin_until(lambda: pub.get_subscription_count() >= 1, 30)
        # Block 0 first, processed before the flood: the sequencer knows where the stream starts
        # (a loss before the first block a reader ever sees is no gap to it).
        pub.publish(waveform(0, np.full(size, 1.0), FS, "voltage", "V"))
        assert test_node.spin_until(lambda: len(processed()) == 1, 60)
        t0 = time.monotonic()
        for k in range(1, n + 1):
            pub.publish(waveform(k * size, np.full(size, 1.0), FS, "voltage", "V"))
        flood_s = time.monotonic() - t0
        pub.publish(waveform((n + 1) * size, np.full(size, 1.0), FS, "voltage", "V"))   # after the flood
        assert test_node.spin_until(lambda: drive and drive[-1].first_sample == (n + 1) * size, 60)
        # The sequencer's count of what the gaps left out arrives on /diagnostics: wait for all of it.
        assert test_node.spin_until(
            lambda: len(processed()) + count(diags, fqn, "missing_samples") // size == n + 2, 30), \
            (len(processed()), count(diags, fqn, "missing_samples") // size)
        test_node.spin_until(lambda: False, 1.0)   # a last status, for the middleware's count
    finally:
        stop_process(proc)
    out = processed()
    missing = count(diags, fqn, "missing_samples")
    lost_reported = count(diags, fqn, "messages_lost")
    print(f"flood of {n} blocks in {flood_s:.2f} s: {len(out)} processed, {missing // size} reported missing "
          f"(sequencer), {lost_reported} reported lost (DDS)")
    assert len(out) < n, "the flood overflowed nothing: it tests no loss"
    # Reported by the sequencer, exactly: processed + reported missing = sent (n + 2 blocks).
    assert len(out) + missing // size == n + 2
    assert missing % size == 0
    assert min(out) == 0 and max(out) == (n + 1) * size
    # The middleware's own count (Fast DDS: the samples it knows it lost) is a lower bound only:
    # seen here from 0 to 1259 of 2269-3972 lost, so processed + messages_lost = sent does not
    # hold; it never claims more than were lost.
    assert lost_reported <= missing // size, (lost_reported, missing // size)


# ---------------------------------------------------------------------------------------------
# 5. A second graph in the same namespace is refused; the running one is untouched.
# ---------------------------------------------------------------------------------------------
def test_a_second_graph_is_refused_and_the_running_one_goes_on(test_node, tmp_path):

    measured = test_node.collect(Waveform, "measured_position")
    diags = test_node.collect(DiagnosticArray, "/diagnostics", qos=1000)
    env = dict(os.environ)
    overrides = {"trajectory_generator": {"duration_s": 0.0}, "tube_sim": {"hysteresis_enabled": False}}
    with graph(test_node, overrides=overrides, realtime=True, log_dir=tmp_path,
               extra_subscribers={"measured_position": 1}) as procs:
        assert test_node.spin_until(lambda: len(measured) >= 30, 60, procs)
        exp = run_spinning(test_node, [sys.executable, "-m", "piezo_experiments.cli", "run", "--freq", "25",
                                       "--out", str(tmp_path / "exp")], env=env)
        assert exp.returncode == 3, exp.stdout + exp.stderr
        assert "refused: a positioning graph already runs in /piezo" in exp.stderr, exp.stderr
        launcher = run_spinning(test_node, [str(resolve_executable("piezo_bringup", "launcher"))], env=env)
        assert launcher.returncode == 3, launcher.stdout + launcher.stderr
        assert "[launcher] refused: a positioning graph already runs in /piezo" in launcher.stderr
        single = start_executable("piezo_feedforward", "trajectory_generator", log_path=tmp_path / "second.log")
        assert test_node.spin_until(lambda: single.poll() is not None, 60) and single.returncode == 3
        assert "refused to start: /piezo/trajectory_generator is already running" in \
            (tmp_path / "second.log").read_text()
        for node in ("amplifier", "tube_sim"):
            assert state(test_node, f"/piezo/{node}") == "active"
        n = len(measured)
        assert test_node.spin_until(lambda: len(measured) >= n + 30, 30, procs)
        procs.check_alive()
    # The running graph's own stream only: in order, on its block grid, never a block twice (a second
    # generator would interleave its own). A real-time graph on a loaded machine may still miss its
    # deadlines while the refused processes start: every such hole is one the simulator reported
    # (late blocks dropped or underruns, on /diagnostics), never a silent one.
    firsts = [m.first_sample for m in measured]
    steps = np.diff(firsts)
    assert np.all(steps > 0) and np.all(steps % BLOCK == 0), "the running graph's stream broke: " + str(
        sorted(set(steps.tolist()))[:5])
    holes = int(np.sum(steps - BLOCK))
    if holes:
        said = {key: count(diags, "/piezo/tube_sim", key) for key in ("late_dropped", "underrun")}
        assert any(said.values()), f"{holes} samples missing from measured_position and tube_sim said nothing"


# ---------------------------------------------------------------------------------------------
# 6. An experiment that measured nothing usable exits non-zero.
# ---------------------------------------------------------------------------------------------
def test_an_experiment_that_measures_only_nan_exits_non_zero(test_node, tmp_path):
    # A broken DAQ stand-in: answers every amplifier_input block with a NaN measured block.
    pub = test_node.node.create_publisher(Waveform, "measured_position", waveform_qos())
    test_node.node.create_subscription(
        Waveform, "amplifier_input",
        lambda m: pub.publish(waveform(m.first_sample, np.full(len(m.samples), np.nan))), waveform_qos())
    exp = subprocess.Popen([sys.executable, "-m", "piezo_experiments.cli", "run", "--hardware", "external",
                            "--freq", "50", "--periods", "3", "--out", str(tmp_path / "exp")],
                           env=dict(os.environ), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 180
    while exp.poll() is None and time.monotonic() < deadline:
        test_node.spin_for(0.1)
    if exp.poll() is None:
        exp.kill()
    out = exp.communicate()[0]
    assert exp.returncode == 1, out[-3000:]
    assert "measured nothing usable" in out or "no usable" in out, out[-3000:]


# ---------------------------------------------------------------------------------------------
# 7. A reader that never matches: the producer says what it waits for, then sends to those it has.
# ---------------------------------------------------------------------------------------------
def test_a_producer_waiting_for_a_reader_that_never_comes_says_so_and_then_sends(test_node, tmp_path):
    fqn = "/piezo/tube_sim"
    events: list[tuple[str, object]] = []   # arrival order of the two kinds of evidence
    test_node.node.create_subscription(DiagnosticArray, "/diagnostics",
                                       lambda m: events.append(("diag", m)), 100)
    test_node.node.create_subscription(Waveform, "measured_position",
                                       lambda m: events.append(("measured", m)), waveform_qos())
    # Two readers asked for, one (this test's) will ever come.
    proc = start_executable("piezo_plant_sim", "tube_sim", "-p", "hysteresis_enabled:=false",
                            "-p", "sensor_noise_rms:=0.0", "-p", "wait_for_subscribers:=2",
                            log_path=tmp_path / "tube_sim.log")
    pub = test_node.node.create_publisher(Waveform, "drive", waveform_qos())

    def held_texts() -> list[str]:
        return [kv.value for kind, m in events if kind == "diag" for st in m.status if fqn in st.name
                for kv in st.values if kv.key == "last_held_for_readers"]

    def measured() -> list[Waveform]:
        return [m for kind, m in events if kind == "measured"]

    try:
        test_node.lifecycle().activate(fqn, 60.0)
        assert test_node.spin_until(lambda: pub.get_subscription_count() >= 1, 30)
        for k in range(20):
            pub.publish(waveform(k * BLOCK, np.full(BLOCK, 100.0), FS, "voltage", "V"))
        assert test_node.spin_until(lambda: len(measured()) >= 20, 60), (len(measured()), held_texts())
    finally:
        stop_process(proc)
    texts = held_texts()
    # (How many it holds at each report depends on how fast the 20 blocks came through.)
    assert any(re.fullmatch(r"holding \d+ messages of measured_position for \d+ s: 1 of 2 readers matched", t)
               for t in texts), texts
    assert any(t.startswith("measured_position: 1 of 2 readers matched after 10 s; sending the 20 held")
               for t in texts), texts
    # Said before it sent, and then nothing lost: the 20 blocks in order from sample 0.
    first_held = next(i for i, (kind, m) in enumerate(events) if kind == "diag" and any(
        kv.key == "last_held_for_readers" for st in m.status for kv in st.values))
    first_measured = next(i for i, (kind, _) in enumerate(events) if kind == "measured")
    assert first_held < first_measured, (first_held, first_measured)
    assert [m.first_sample for m in measured()] == [k * BLOCK for k in range(20)]
