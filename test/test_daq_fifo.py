"""tube_sim in real-time mode behaves like a DAQ output FIFO on a wall-time clock.

Prefill, one transfer per block period, underruns counted and held, late blocks dropped (never
played late), and output resumes at the clock's own position with the drive held in between.
"""

import math
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from graph_helpers import start_executable, stop_process, waveform
from piezo_waveform.ros_glue import samples_of

from piezo_msgs.msg import Waveform

BLOCK = 1024
FS = 63000.0


def counter(diags, key: str) -> int:
    best = 0
    for arr in diags:
        for st in arr.status:
            if "tube_sim" in st.name:
                for kv in st.values:
                    if kv.key == key:
                        best = max(best, int(float(kv.value)))
    return best


def test_realtime_fifo_prefills_counts_underruns_drops_late_blocks_and_holds(test_node, tmp_path):
    proc = start_executable("piezo_plant_sim", "tube_sim", "-p", "realtime:=true", "-p", "prefill_blocks:=3",
                            "-p", "hysteresis_enabled:=false", "-p", "sensor_noise_rms:=0.0",
                            "-p", "wait_for_subscribers:=1", log_path=tmp_path / "tube_sim.log")
    try:
        measured = test_node.collect(Waveform, "measured_position")
        diags = test_node.collect(DiagnosticArray, "/diagnostics", qos=100)
        test_node.lifecycle().activate("/piezo/tube_sim", 60.0)
        pub = test_node.node.create_publisher(Waveform, "drive", 100)
        assert test_node.spin_until(lambda: pub.get_subscription_count() >= 1, 30)

        def send(first):
            pub.publish(waveform(first, np.full(BLOCK, 50.0), quantity="voltage", unit="V"))

        # Two blocks are below the prefill: nothing may come out yet.
        send(0)
        send(BLOCK)
        test_node.spin_for(0.5)
        assert measured == []
        # The third completes the prefill: the clock starts at sample 0 and plays one block per period.
        send(2 * BLOCK)
        assert test_node.spin_until(lambda: len(measured) >= 3, 10)
        # Paced, not all at once: the node stamps each block when it puts it out (its own clock, not
        # when this test got round to reading it); the nominal spacing of blocks 0 and 2 is two periods,
        # one period of slack covers a late first transfer.
        stamps = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in measured]
        t0 = stamps[0]
        assert stamps[2] - stamps[0] >= BLOCK / FS, np.diff(stamps[:3])
        # Starved: underruns are counted, nothing is published for them, the clock runs on.
        test_node.spin_for(1.0)
        assert len(measured) == 3
        assert test_node.spin_until(lambda: counter(diags, "underrun") >= 5, 10), counter(diags, "underrun")
        # Blocks whose time has passed are dropped and counted, never played late.
        for k in range(3, 6):
            send(k * BLOCK)
        assert test_node.spin_until(lambda: counter(diags, "late_dropped") >= 3 * BLOCK, 10)
        test_node.spin_for(0.3)
        assert len(measured) == 3
        # Blocks ahead of the clock are queued and played when due, at their own indices (2 s ahead: a
        # margin for this test being descheduled before it sends them; the FIFO holds 4096 blocks).
        ahead = math.ceil((time.time() - t0 + 2.0) * FS / BLOCK) * BLOCK
        for k in range(3):
            send(ahead + k * BLOCK)
        assert test_node.spin_until(lambda: len(measured) >= 6, 20)
    finally:
        assert stop_process(proc) == 0

    assert [m.first_sample for m in measured] == [0, BLOCK, 2 * BLOCK] + [ahead + k * BLOCK for k in range(3)]
    y = [samples_of(m) for m in measured]
    # During the underruns the DAQ held 50 V: the tube went on settling towards 50 V x 0.01504 um/V
    # (it neither stopped nor dropped to zero), so output resumes at the settled position.
    settled = 50.0 * 0.015035518545748961
    before, after = y[2][-1], y[3][0]
    assert 0.5 < before < 1.1  # 48 ms into the 50 V step: still ringing at 212 Hz
    assert abs(after - settled) < 0.002 * settled
    assert np.max(np.abs(np.concatenate(y[3:]) - settled)) < 0.002 * settled
    assert np.all(np.isfinite(np.concatenate(y)))
