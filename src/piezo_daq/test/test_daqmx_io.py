"""The driver's nidaqmx layer against the emulator (in this process): configure reasons, stale tasks, fault mapping."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest
from nidaqmx.errors import DaqError, DaqReadError, RpcError
from piezo_daq.daqmx_io import ConfigureError, DaqmxDevice, classify
from piezo_daq.emulator import DaqmxEmulator, pcie_6361
from piezo_daq.parameters import driver_settings
from piezo_model.parameters import defaults


def settings(**kw):
    v = defaults("daq_driver")
    v.update(kw)
    return driver_settings(v)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_configure_reasons_name_the_device_the_channel_the_server_or_what_to_install(emu):
    cases = [
        (settings(grpc_address=emu.address, device="Dev9"), "device 'Dev9' not found on the NI gRPC Device Server "
         f"at {emu.address}; devices there: Dev1 (PCIe-6361)"),
        (settings(grpc_address=emu.address, ai_channel="ai16"), "AI channel 'Dev1/ai16' does not exist: Dev1 "
         "(PCIe-6361) has AI channels Dev1/ai0, Dev1/ai1"),
        (settings(grpc_address=emu.address, ao_range_v=12.0), "adding AO channel(s) Dev1/ao0 at +-12 V"),
        (settings(grpc_address=f"127.0.0.1:{free_port()}"), "(connection refused or failed)"),
        (settings(grpc_address=""), "NI-DAQmx is not installed on this machine: install the NI-DAQmx driver"),
    ]
    for s, reason in cases:
        t0 = time.monotonic()
        with pytest.raises(ConfigureError) as err:
            DaqmxDevice(s, "t").open()
        assert reason in str(err.value)
        assert time.monotonic() - t0 < 5.0
    assert emu.model.sessions == {}  # nothing left behind on the server


def test_the_tasks_are_the_drivers_and_a_stale_server_task_is_cleared(emu):
    s = settings(grpc_address=emu.address)
    dev = DaqmxDevice(s, "piezo_daq/piezo/daq_driver")
    dev.open()
    assert sorted(emu.model.sessions) == ["piezo_daq_piezo_daq_driver_ai", "piezo_daq_piezo_daq_driver_ao"]
    log = [str(r) for r in emu.rpc_log]
    assert any("CfgSampClkTiming(task='piezo_daq_piezo_daq_driver_ai', source='/Dev1/ao/SampleClock'" in x
               for x in log)
    assert any("CfgDigEdgeStartTrig" in x and "/Dev1/ao/StartTrigger" in x for x in log)
    assert any("WRITE_ATTRIBUTE_REGEN_MODE" in x and "DO_NOT_ALLOW_REGEN" in x for x in log)
    assert dev.rate_hz == pytest.approx(100e6 / round(100e6 / 63000.0))
    dev.drop()  # as after a lost connection: the server still holds both tasks
    again = DaqmxDevice(s, "piezo_daq/piezo/daq_driver")
    again.open()
    assert len(emu.model.sessions) == 2 and all(not t.channels[1:] for t in emu.model.sessions.values())
    again.close()
    assert emu.model.sessions == {}


@pytest.fixture
def paced_emu():
    # The sample clock runs on data: a 16 ms prefill cannot run dry while a loaded host schedules the test.
    e = DaqmxEmulator([pcie_6361()], clock="paced")
    e.start()
    yield e
    e.stop()


def test_stream_through_the_device_and_read_timeouts_name_the_stopped_output(paced_emu):
    emu = paced_emu
    s = settings(grpc_address=emu.address, block_size=512, prefill_blocks=2)
    dev = DaqmxDevice(s, "t")
    dev.open()
    out = np.zeros((1, 512))
    code = 1638 * 20.0 / 65536  # a value the 16-bit DAC puts out exactly
    dev.start(np.full((1, 1024), code))
    dev.write(np.full((1, 512), -code))
    assert dev.read(out, 512) == 512 and out[0, 0] == 0.0 and np.all(out[0, 1:] == code)
    assert dev.generated() == 1536  # the paced clock generates what is written at once
    emu.force_underflow()
    with pytest.raises(Exception) as err:  # the read waits for samples that never come: why?
        dev.read(out, 512)
        dev.read(out, 512)
        dev.read(out, 512)
    assert err.value.kind == "ao_underflow" and err.value.alive and err.value.code == -200290
    dev.stop()
    dev.ramp(np.linspace(0.5, 0.0, 300)[None, :])
    assert emu.model.held_output()[0] == 0.0
    dev.start(np.zeros((1, 1024)))  # continuous again after the finite ramp
    dev.write(np.zeros((1, 512)))
    assert dev.read(out, 512) == 512
    dev.stop()
    dev.close()


def test_nidaqmx_errors_map_to_the_drivers_faults():
    assert classify(DaqError("x", -200290), "write").kind == "ao_underflow"
    assert classify(DaqError("x", -200279), "read").kind == "ai_overflow"
    timeout = classify(DaqReadError("x", -200284, 17), "read")
    assert (timeout.kind, timeout.samples_read, timeout.alive) == ("clock_stalled", 17, True)
    assert classify(DaqError("x", -200077), "start").kind == "device_error"
    import grpc

    lost = classify(RpcError(grpc.StatusCode.UNAVAILABLE, "Failed to connect to server"), "write")
    assert (lost.kind, lost.alive) == ("connection_lost", False) and "UNAVAILABLE" in lost.detail
    assert classify(RpcError(grpc.StatusCode.DEADLINE_EXCEEDED, "Deadline Exceeded"), "read").kind == \
        "connection_lost"


def test_a_bench_trial_passes_only_with_every_block_fed_measured_never_held_and_no_fault():
    """The benchmark's verdict on a trial (the timing itself is ``make bench``'s, not a unit test's)."""
    from piezo_daq.bench import trial_passed

    good = {"blocks_fed": 20, "blocks_measured": 20, "held_blocks": 0, "faults": []}
    assert trial_passed(good, n_blocks=20)
    assert trial_passed({**good, "blocks_measured": 21}, n_blocks=20)  # the stop's ramp is measured too
    assert not trial_passed({**good, "blocks_fed": 19}, n_blocks=20)
    assert not trial_passed({**good, "blocks_measured": 19}, n_blocks=20)
    assert not trial_passed({**good, "held_blocks": 1}, n_blocks=20)
    assert not trial_passed({**good, "faults": ["ao_underflow"]}, n_blocks=20)


def test_driver_and_emulator_equal_the_simulators_chain_bit_for_bit():
    """Through the real nidaqmx client and the driver's I/O, paced clock, exact rates, the paper's parameters:
    measured_position is the simulator's amplifier + tube + sensor (same seed) fed with the DAC's codes."""
    from pathlib import Path

    from piezo_daq.driver_core import DriverCore
    from piezo_daq.emulator.cli import build_emulator
    from piezo_daq.emulator.plant import channel_parameters
    from piezo_daq.emulator.tasks import quantize
    from piezo_model.builders.amplifier import amplifier_from_params
    from piezo_model.builders.plant import plant_from_params

    config = Path(__file__).resolve().parents[2] / "piezo_bringup" / "config"
    files = [config / "params.yaml", config / "paper.yaml"]
    if not all(f.is_file() for f in files):
        pytest.skip("the shipped parameter files are not beside this package")
    e = build_emulator(files, clock="paced", exact_rates=True)
    e.start()
    try:
        s = settings(grpc_address=e.address, realtime=False)
        dev = DaqmxDevice(s, "eq")
        dev.open()
        out = {}
        core = DriverCore(s, lambda a, f, x: out.__setitem__(f, x.copy()), lambda *a: None)
        b, n_blocks = s.block_size, 40
        u = 6.0 * np.sin(2 * np.pi * 75.0 * np.arange(n_blocks * b) / s.sample_rate_hz)
        core.start(dev)
        for k in range(n_blocks):
            core.accept(0, k * b, u[k * b:(k + 1) * b], s.sample_rate_hz)
        deadline = time.monotonic() + 30
        while sum(f < n_blocks * b for f in out) < n_blocks and time.monotonic() < deadline:
            time.sleep(0.01)
        core.stop()
        dev.close()
    finally:
        e.stop()
    measured = np.concatenate([out[k * b] for k in range(n_blocks)])
    amp, tube = channel_parameters(files, "/piezo")
    assert tube["sensor_noise_rms"] == 0.03 and tube["truth_resonance_shift"] == -0.01  # paper.yaml applies
    a, p = amplifier_from_params(amp), plant_from_params(tube)
    codes = quantize(u.copy(), -10.0, 10.0, 16)
    sim = np.concatenate([p.process("voltage", a.process(codes[i:i + b])[0])[0] for i in range(0, len(u), b)])
    assert np.array_equal(measured, sim)
