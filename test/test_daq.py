"""daq_driver end to end: the real nidaqmx client inside the driver process, our emulator in another process.

The driver is started as ``ros2 run piezo_daq daq_driver`` would start it and is talked to only over its
topics and services; the emulator (``daq_emulator --port 0``) only over NI's gRPC protocol (the driver)
and its control service (fault injection). In every test: the driver survives, no measured block is
lost (every input block written before the end has its measured block, once), and the diagnostics
name what happened.
"""

from __future__ import annotations

import time

import numpy as np
from daq_helpers import (
    ACTIVATE,
    BLOCK,
    CONFIGURE,
    DEACTIVATE,
    FS,
    Feeder,
    collect,
    counter,
    driver,
    emulator,
    held_total,
    measured_samples,
    set_parameters,
    state,
    value,
    wait_state,
)
from diagnostic_msgs.msg import DiagnosticStatus
from graph_helpers import stop_process

from piezo_msgs.msg import Waveform

FQN = "/piezo/daq_driver"
LSB = 20.0 / 65536  # AO and AI: 16 bits over +-10 V


def sine(amplitude_v=2.0, f_hz=50.0):
    return lambda n: amplitude_v * np.sin(2 * np.pi * f_hz * n / FS)


def contiguous(blocks, diags=None) -> list[int]:
    """First samples of the measured blocks, checked: none twice, and no hole but where the driver held.

    On this shared machine the test's own feeder can be late; the driver then holds the output (it never
    writes in the past) and measures nothing for those samples, and says so (``held_samples``). Without
    ``diags`` no hole is allowed.
    """
    firsts = sorted(int(b.first_sample) for b in blocks)
    assert len(set(firsts)) == len(firsts), "a measured block came twice"
    holes = sum(b - a - BLOCK for a, b in zip(firsts, firsts[1:]))
    allowed = held_total(diags) if diags is not None else 0
    assert holes <= allowed, f"{holes} samples without a measured block, {allowed} held: measured blocks were lost"
    return firsts


def loopback_error(blocks, sent: np.ndarray) -> float:
    """Largest |measured[n] - DAC(sent[n - 1])| where sample n - 1 was written from the input (not held)."""
    idx, pos = measured_samples(blocks)
    have = set(idx.tolist())
    ok = np.array([i >= 1 and (i - 1) in have for i in idx])
    dac = np.clip(np.round(sent / LSB), -32768, 32767) * LSB  # the 16-bit DAC: full scale is 10 V - 1 LSB
    return float(np.max(np.abs(pos[ok] - dac[idx[ok] - 1])))


def errors(diags) -> list[str]:
    return [s.message for arr in diags for s in arr.status
            if "daq_driver" in s.name and s.level >= DiagnosticStatus.ERROR]


def reported(diags, *parts: str) -> bool:
    """Some error status of the driver names every one of ``parts``."""
    return any(all(p in m for p in parts) for m in errors(diags))


def test_configure_activate_stream_deactivate_ramps_to_zero(test_node, tmp_path):
    diags, measured, limits = collect(test_node)
    with emulator(log_path=tmp_path / "emu.log") as emu, driver(emu.address, log_path=tmp_path / "drv.log") as proc:
        lc = test_node.lifecycle()
        assert lc.transition(FQN, CONFIGURE, 20.0)
        assert test_node.spin_until(lambda: limits, 5.0)
        feeder = Feeder(test_node, "amplifier_input", sine(), n_blocks=400)
        assert lc.transition(FQN, ACTIVATE, 10.0)
        assert test_node.spin_until(lambda: len(measured) >= 40, 20.0)
        assert lc.transition(FQN, DEACTIVATE, 10.0)   # while the input still comes: the output is not at 0
        n_at_stop = feeder.sent
        # The ramp is out when the card holds 0 V and the driver's diagnostics say it wrote 0 V last.
        assert test_node.spin_until(lambda: emu.state()["held_output_v"] == [0.0, 0.0]
                                    and float(value(diags, "last_written_v") or "nan") == 0.0, 20.0)
        assert proc.poll() is None
    assert proc.returncode == 0
    lim = limits[-1]
    assert (lim.input_range_v, lim.gain, lim.drive_quantity, lim.output_voltage_limit_v) == (10.0, 20.0, "voltage",
                                                                                            300.0)
    firsts = contiguous(measured, diags)
    assert firsts[0] == 0 and len(firsts) >= 40
    assert all(b.sample_rate == FS and b.quantity == "position" and b.unit == "um" for b in measured)
    # The ramp was measured and published after the last input block written, and the output is at 0.
    assert firsts[-1] < n_at_stop * BLOCK + 16 * BLOCK
    # The plant answers the input: measured[n] follows input[n - 1] through the amplifier and tube.
    idx, pos = measured_samples(measured)
    u = sine()(idx - 1)
    keep = idx > 2 * BLOCK
    assert np.corrcoef(u[keep], pos[keep])[0, 1] > 0.9
    assert not errors(diags)


def test_clipping_and_nonfinite_are_never_written(test_node, tmp_path):
    """Loopback wiring (AI k = AO k one tick later): measured[n + 1] is exactly what was written at n."""
    diags, measured, _ = collect(test_node)
    with emulator("--backend", "loopback", log_path=tmp_path / "emu.log") as emu, \
            driver(emu.address, log_path=tmp_path / "drv.log") as proc:
        feeder = Feeder(test_node, "amplifier_input", sine(3.0, 40.0), n_blocks=60)  # more than the prefill
        wild = sine(3.0, 40.0)(10 * BLOCK + np.arange(BLOCK))
        wild[100:110] = 15.0
        wild[500:503] = -12.5
        feeder.overrides[10] = wild
        bad = sine(3.0, 40.0)(12 * BLOCK + np.arange(BLOCK))
        bad[7], bad[300:302], bad[900] = np.nan, np.inf, -np.inf
        feeder.overrides[12] = bad
        assert test_node.lifecycle().transition(FQN, CONFIGURE, 20.0)
        assert test_node.lifecycle().transition(FQN, ACTIVATE, 10.0)
        assert test_node.spin_until(lambda: len(measured) >= 26, 20.0)
        assert proc.poll() is None
        assert stop_process(proc) == 0  # SIGINT while active: the node deactivates first, ramping to 0 V
        held = emu.state()["held_output_v"]
        # Take in the ramp's measured blocks: the last one ends in the zeros that pad the ramp to a block.
        assert test_node.spin_until(lambda: np.all(np.asarray(max(measured, key=lambda b: b.first_sample)
                                                              .samples[-900:]) == 0.0), 10.0)
    assert held == [0.0, 0.0]
    blocks = [b for b in measured if b.first_sample < 26 * BLOCK]
    idx, got = measured_samples(blocks)
    written = feeder.expected(26)
    for i in np.nonzero(~np.isfinite(written))[0]:  # held at the last finite value, then clipped
        written[i] = written[i - 1]
    written = np.clip(written, -10.0, 10.0)
    assert np.all(np.isfinite(got)) and np.max(np.abs(got)) <= 10.0
    assert idx[0] != 0 or got[0] == 0.0  # before the first tick the output was at rest
    assert loopback_error(blocks, written) <= 1e-12
    # The stop, seen through the loopback: the last sample written, then the raised cosine over
    # stop_ramp_s (0.05 s: 3125 samples, in 4 blocks) to 0; the slew limit alone would allow 5.3 V per sample.
    idx, tail = measured_samples(sorted(measured, key=lambda b: b.first_sample)[-4:])
    assert np.array_equal(np.diff(idx), np.ones(len(idx) - 1)) and len(tail) == 4 * BLOCK
    n = round(0.05 * FS)
    cosine = tail[0] * (1 + np.cos(np.pi * np.arange(1, n + 1) / n)) / 2
    assert np.max(np.abs(tail[1:n + 1] - cosine)) <= LSB and np.all(tail[n:] == 0.0)
    assert np.max(np.abs(np.diff(tail))) <= abs(tail[0]) * np.sin(np.pi / (2 * n)) + LSB
    contiguous(measured, diags)
    assert counter(diags, "ao_clipped") == 13
    assert counter(diags, "nonfinite") == 4


def test_injected_underflow_ramps_to_zero_goes_inactive_and_restarts(test_node, tmp_path):
    diags, measured, _ = collect(test_node)
    with emulator(log_path=tmp_path / "emu.log") as emu, driver(emu.address, log_path=tmp_path / "drv.log") as proc:
        Feeder(test_node, "amplifier_input", sine(4.0, 30.0), n_blocks=2000)
        lc = test_node.lifecycle()
        assert lc.transition(FQN, CONFIGURE, 20.0) and lc.transition(FQN, ACTIVATE, 10.0)
        assert test_node.spin_until(lambda: len(measured) >= 30, 20.0)
        emu.control("force_underflow")
        assert wait_state(test_node, FQN, "inactive", 10.0)
        assert test_node.spin_until(lambda: emu.state()["held_output_v"] == [0.0, 0.0]
                                    and "ao_underflow" in (value(diags, "fault") or ""), 20.0)
        before = list(measured)
        assert lc.transition(FQN, ACTIVATE, 10.0)  # a fault is not the end: activate starts again
        assert test_node.spin_until(lambda: len(measured) >= len(before) + 3, 20.0)
        lc.deactivate(FQN, 10.0)
        assert proc.poll() is None
    contiguous(before, diags)  # up to the fault: no hole (the partial last block, if any, is in)
    assert counter(diags, "ao_underflow") == 1  # one injected, one reported
    assert any("ao_underflow" in m and "ramped" in m for m in errors(diags))
    assert value(diags, "fault").startswith("ao_underflow: output ramped from ")


def test_input_overflow_ramps_to_zero_and_goes_inactive(test_node, tmp_path):
    diags, measured, _ = collect(test_node)
    with emulator(log_path=tmp_path / "emu.log") as emu, driver(emu.address, log_path=tmp_path / "drv.log") as proc:
        Feeder(test_node, "amplifier_input", sine(4.0, 30.0), n_blocks=2000)
        lc = test_node.lifecycle()
        assert lc.transition(FQN, CONFIGURE, 20.0) and lc.transition(FQN, ACTIVATE, 10.0)
        assert test_node.spin_until(lambda: len(measured) >= 20, 20.0)
        emu.control("force_overflow")
        assert wait_state(test_node, FQN, "inactive", 10.0)
        assert test_node.spin_until(lambda: emu.state()["held_output_v"] == [0.0, 0.0]
                                    and reported(diags, "ai_overflow", "-200279"), 20.0)
        assert proc.poll() is None
    contiguous(measured, diags)


def test_unknown_device_channel_or_server_refuses_configure_with_the_reason(test_node, tmp_path):
    diags, _, _ = collect(test_node)
    with emulator(log_path=tmp_path / "emu.log") as emu, \
            driver(emu.address, "device:=Dev9", log_path=tmp_path / "drv.log") as proc:
        lc = test_node.lifecycle()
        assert not lc.transition(FQN, CONFIGURE, 20.0)
        assert state(test_node, FQN) == "unconfigured"
        assert test_node.spin_until(lambda: reported(diags, "'Dev9' not found", "Dev1 (PCIe-6361)"), 10.0)

        assert all(r.successful for r in set_parameters(test_node, FQN, device="Dev1", ao_channel="ao7"))
        assert not lc.transition(FQN, CONFIGURE, 20.0)
        assert test_node.spin_until(lambda: reported(diags, "'Dev1/ao7' does not exist", "Dev1/ao0, Dev1/ao1"), 10.0)

        dead = emu.port + 1 if emu.port < 65535 else emu.port - 1
        assert all(r.successful for r in set_parameters(test_node, FQN, ao_channel="ao0",
                                                        grpc_address=f"127.0.0.1:{dead}"))
        t0 = time.monotonic()
        assert not lc.transition(FQN, CONFIGURE, 20.0)
        assert time.monotonic() - t0 < 10.0
        unreachable = f"cannot reach an NI gRPC Device Server at 127.0.0.1:{dead}"
        assert test_node.spin_until(lambda: reported(diags, unreachable), 10.0)

        assert all(r.successful for r in set_parameters(test_node, FQN, grpc_address=""))
        assert not lc.transition(FQN, CONFIGURE, 20.0)
        assert test_node.spin_until(lambda: reported(diags, "NI-DAQmx is not installed", "grpc_address"), 10.0)

        assert all(r.successful for r in set_parameters(test_node, FQN, grpc_address=emu.address))
        assert lc.transition(FQN, CONFIGURE, 20.0)
        assert state(test_node, FQN) == "inactive"
        assert proc.poll() is None
    assert proc.returncode == 0


def test_lost_server_mid_run_goes_inactive_and_reconnects(test_node, tmp_path):
    diags, measured, _ = collect(test_node)
    # A deep FIFO (1 s) and a 2 s lead: this test is about the server going away, and on a loaded machine
    # (the full suite) an 8-block FIFO ran dry before it (ao_underflow at sample 23552, twice).
    with emulator(log_path=tmp_path / "emu1.log") as first, \
            driver(first.address, "prefill_blocks:=64", log_path=tmp_path / "drv.log") as proc:
        Feeder(test_node, "amplifier_input", sine(), n_blocks=3000, lead_s=2.0)
        lc = test_node.lifecycle()
        assert lc.transition(FQN, CONFIGURE, 20.0) and lc.transition(FQN, ACTIVATE, 10.0)
        assert test_node.spin_until(lambda: len(measured) >= 20, 20.0)
        assert not any("underflow" in m for m in errors(diags)), errors(diags)
        first.kill()  # SIGKILL: no goodbye
        assert wait_state(test_node, FQN, "inactive", 20.0)
        before = list(measured)
        with emulator("--port", str(first.port), log_path=tmp_path / "emu2.log"):  # the server comes back
            assert lc.transition(FQN, ACTIVATE, 20.0)  # reconnects, clears its stale tasks, streams again
            assert test_node.spin_until(lambda: len(measured) >= len(before) + 3, 20.0)
            lc.deactivate(FQN, 10.0)
        assert proc.poll() is None
    contiguous(before, diags)
    assert any("connection_lost" in m and "UNAVAILABLE" in m for m in errors(diags))


def test_a_frozen_server_is_noticed_within_the_deadlines_and_its_stale_tasks_are_cleared(test_node, tmp_path):
    """SIGSTOP: the connection stays up and nothing answers. nidaqmx would wait for ever; the driver's deadlines
    end the call, the node goes inactive, and after SIGCONT activate reconnects and clears the old tasks."""
    diags, measured, _ = collect(test_node)
    with emulator(log_path=tmp_path / "emu.log") as emu, \
            driver(emu.address, "rpc_timeout_s:=1.0", log_path=tmp_path / "drv.log") as proc:
        Feeder(test_node, "amplifier_input", sine(), n_blocks=3000)
        lc = test_node.lifecycle()
        assert lc.transition(FQN, CONFIGURE, 20.0) and lc.transition(FQN, ACTIVATE, 10.0)
        assert test_node.spin_until(lambda: len(measured) >= 20, 20.0)
        emu.freeze()
        try:
            assert wait_state(test_node, FQN, "inactive", 20.0)
        finally:
            emu.thaw()
        before = list(measured)
        assert lc.transition(FQN, ACTIVATE, 20.0)
        assert test_node.spin_until(lambda: len(measured) >= len(before) + 3, 20.0)  # streaming again
        lc.deactivate(FQN, 10.0)
        sessions = emu.state()["sessions"]
        assert proc.poll() is None
    contiguous(before, diags)
    assert any("connection_lost" in m and "DEADLINE_EXCEEDED" in m for m in errors(diags))
    assert sessions == ["piezo_daq_piezo_daq_driver_ai", "piezo_daq_piezo_daq_driver_ao"]


def test_two_axes_share_the_clock_with_aligned_indices_and_no_cross_talk(test_node, tmp_path):
    diags = collect(test_node)[0]
    got = {ax: test_node.collect(Waveform, f"/{ax}/measured_position") for ax in ("piezo_x", "piezo_y")}
    with emulator("--backend", "loopback", log_path=tmp_path / "emu.log") as emu, \
            driver(emu.address, "axes:=[/piezo_x, /piezo_y]", "ao_channel:=ao0:1", "ai_channel:=ai0, ai1",
                   log_path=tmp_path / "drv.log") as proc:
        fx = Feeder(test_node, "/piezo_x/amplifier_input", sine(3.0, 50.0), n_blocks=400)
        fy = Feeder(test_node, "/piezo_y/amplifier_input", lambda n: -1.0 + 2e-5 * n, n_blocks=400)
        lc = test_node.lifecycle()
        assert lc.transition(FQN, CONFIGURE, 20.0) and lc.transition(FQN, ACTIVATE, 10.0)
        # Axis y misses three blocks once the stream runs (the driver starts on the first prefill both axes
        # have, wherever the feeders' first matched blocks put it): it holds, x goes on.
        assert test_node.spin_until(lambda: got["piezo_x"] and got["piezo_y"], 30.0)
        k = fy.sent + 2
        fy.skip = {k, k + 1, k + 2}
        end = k + 20
        assert test_node.spin_until(lambda: all(max(b.first_sample for b in got[ax]) >= end * BLOCK for ax in got),
                                    30.0)
        assert lc.transition(FQN, DEACTIVATE, 10.0)
        assert proc.poll() is None
    fx_firsts = {int(b.first_sample) for b in got["piezo_x"] if b.first_sample < end * BLOCK}
    fy_firsts = {int(b.first_sample) for b in got["piezo_y"] if b.first_sample < end * BLOCK}
    skipped = {k * BLOCK, (k + 1) * BLOCK, (k + 2) * BLOCK}
    start = min(fx_firsts) // BLOCK
    # The same indices on both axes (one clock); a block the feeder sent late here is held (and reported).
    assert fy_firsts <= fx_firsts - skipped and min(fy_firsts) == start * BLOCK
    assert len(fy_firsts) >= end - start - 3 - 3
    held_x, held_y = (int(x) for x in value(diags, "held_samples").split())
    assert held_y >= 3 * BLOCK
    assert held_x >= BLOCK * (end - start - len(fx_firsts))
    for ax, feeder in (("piezo_x", fx), ("piezo_y", fy)):
        sent = feeder.expected(end)
        if ax == "piezo_y":  # what was written: the last value held through the missing blocks
            sent[k * BLOCK:(k + 3) * BLOCK] = sent[k * BLOCK - 1]
        # Each axis reads exactly its own output one tick later: aligned, and nothing of the other axis.
        assert loopback_error([b for b in got[ax] if b.first_sample < end * BLOCK], sent) <= 1e-12, ax
    assert counter(diags, "piezo_y_input_late") > 0 and counter(diags, "piezo_y_gap") == 1


def test_the_drivers_table_declares_every_parameter_axes_as_a_string_array():
    """``axes`` (default []) is declared from the table like the rest: rclpy would take [] for a byte array."""
    import rclpy
    from piezo_daq.parameters import DAQ_DRIVER
    from piezo_waveform.ros_glue import ParameterHandler
    from rcl_interfaces.msg import ParameterType
    from rclpy.parameter import Parameter

    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node("daq_driver_table", context=context)
        handler = ParameterHandler(node, DAQ_DRIVER, lambda changes: None)
        assert handler.values["axes"] == []  # unset: the table's default
        assert all(node.has_parameter(p.name) for p in DAQ_DRIVER)
        described = node.describe_parameter("axes")
        assert described.type == ParameterType.PARAMETER_STRING_ARRAY
        assert described.description == next(p.description for p in DAQ_DRIVER if p.name == "axes")
        assert node.set_parameters([Parameter("axes", value=["/piezo_x", "/piezo_y"])])[0].successful
        assert handler.values["axes"] == ["/piezo_x", "/piezo_y"]
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
