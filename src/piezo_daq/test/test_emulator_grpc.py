"""The emulator behind NI's gRPC protocol, exercised by the real nidaqmx 1.7 client (in this process): discovery,
errors on the wire, streaming, underflow and overflow, backends."""

from __future__ import annotations

import time

import grpc
import nidaqmx
import nidaqmx.system
import numpy as np
import pytest
from grpc_client_helpers import LSB, configure_pair, opts, ramp, tasks
from nidaqmx._stubs import nidaqmx_pb2 as pb
from nidaqmx._stubs import nidaqmx_pb2_grpc as pb_grpc
from nidaqmx.constants import AcquisitionType, RegenerationMode
from nidaqmx.error_codes import DAQmxErrors
from nidaqmx.errors import DaqError, DaqReadError, DaqWriteError, RpcError
from nidaqmx.stream_readers import AnalogMultiChannelReader
from nidaqmx.stream_writers import AnalogMultiChannelWriter
from piezo_daq.emulator import DaqmxEmulator, DeviceSpec, LoopbackBackend, pcie_6361

# --------------------------------------------------------------------------
# discovery
# --------------------------------------------------------------------------


def test_system_device_discovery(emu, channel):
    system = nidaqmx.system.System(grpc_options=opts(channel))
    assert system.driver_version == (25, 5, 0)
    assert system.devices.device_names == ["Dev1"]
    dev = system.devices["Dev1"]
    assert dev.name == "Dev1"
    assert dev.product_type == "PCIe-6361"
    assert [c.name for c in dev.ao_physical_chans] == ["Dev1/ao0", "Dev1/ao1"]
    assert [c.name for c in dev.ai_physical_chans] == [f"Dev1/ai{i}" for i in range(16)]
    assert dev.ao_voltage_rngs == [-10.0, 10.0]
    assert dev.ai_voltage_rngs[:2] == [-10.0, 10.0]
    assert dev.ao_max_rate == pytest.approx(2.86e6)
    names = [r.method for r in emu.rpc_log]
    assert names[:3] == ["GetSystemInfoAttributeUInt32"] * 3  # version check at interpreter creation


def test_configurable_device_list():
    devs = [pcie_6361("Dev1"), DeviceSpec(name="Stage2", product_type="PXIe-6738", n_ao=4, n_ai=2)]
    with DaqmxEmulator(devs) as e:
        ch = grpc.insecure_channel(e.address)
        system = nidaqmx.system.System.remote(opts(ch))
        assert system.devices.device_names == ["Dev1", "Stage2"]
        stage = system.devices["Stage2"]
        assert stage.product_type == "PXIe-6738"
        assert len(stage.ao_physical_chans) == 4
        assert [c.name for c in stage.ai_physical_chans] == ["Stage2/ai0", "Stage2/ai1"]
        ch.close()


def test_unknown_device_and_channel_errors(emu, channel):
    with nidaqmx.Task(grpc_options=opts(channel)) as t:
        with pytest.raises(DaqError) as ei:
            t.ao_channels.add_ao_voltage_chan("Dev9/ao0")
        assert ei.value.error_code == DAQmxErrors.INVALID_DEVICE_ID == -200220
        with pytest.raises(DaqError) as ei:
            t.ao_channels.add_ao_voltage_chan("Dev1/ao7")
        assert ei.value.error_code == DAQmxErrors.PHYSICAL_CHAN_DOES_NOT_EXIST == -200170
        with pytest.raises(DaqError) as ei:
            t.ao_channels.add_ao_voltage_chan("Dev1/ai0")  # not an AO channel
        assert ei.value.error_code == DAQmxErrors.PHYSICAL_CHAN_DOES_NOT_EXIST
    with pytest.raises(DaqError) as ei:
        _ = nidaqmx.system.System(grpc_options=opts(channel)).devices["Dev9"].product_type
    assert ei.value.error_code == DAQmxErrors.INVALID_DEVICE_ID


def test_unimplemented_rpc_names_method(emu, channel):
    stub = pb_grpc.NiDAQmxStub(channel)
    with pytest.raises(grpc.RpcError) as ei:
        stub.SelfTestDevice(pb.SelfTestDeviceRequest(device_name="Dev1"))
    assert ei.value.code() == grpc.StatusCode.UNIMPLEMENTED
    assert "SelfTestDevice" in ei.value.details()
    # nidaqmx maps UNIMPLEMENTED to RpcError and replaces the details by a generic text
    with nidaqmx.Task(grpc_options=opts(channel)) as t:
        with pytest.raises(RpcError) as ei2:
            t.ai_channels.add_ai_rtd_chan("Dev1/ai0")  # an RTD needs current excitation: a 6361 has none
        assert ei2.value.rpc_code == grpc.StatusCode.UNIMPLEMENTED
        assert "not supported by the NI gRPC Device Server" in ei2.value.description
    assert emu.rpc_log[-2].method == "CreateAIRTDChan"
    assert emu.rpc_log[-2].outcome == "UNIMPLEMENTED"


def test_daqmx_error_wire_format(emu, channel):
    """ni-error trailing metadata + UNKNOWN status, as NI's server sends errors."""
    stub = pb_grpc.NiDAQmxStub(channel)
    with pytest.raises(grpc.RpcError) as ei:
        stub.GetDeviceAttributeString(pb.GetDeviceAttributeStringRequest(device_name="Nope", attribute_raw=0x631))
    assert ei.value.code() == grpc.StatusCode.UNKNOWN
    md = dict(ei.value.trailing_metadata())
    assert md["ni-error"] == "-200220"
    resp = stub.GetErrorString(pb.GetErrorStringRequest(error_code=-200290))
    assert "regeneration of old samples" in resp.error_string


def test_unknown_attribute_is_a_daqmx_error_naming_the_property(emu, channel):
    with nidaqmx.Task(grpc_options=opts(channel)) as t:
        t.ao_channels.add_ao_voltage_chan("Dev1/ao0")
        with pytest.raises(DaqError) as ei:
            _ = t.ao_channels[0].ao_dac_ref_val  # not emulated
        assert ei.value.error_code == DAQmxErrors.ATTRIBUTE_NOT_SUPPORTED_IN_TASK_CONTEXT
        assert "[emulator]" in str(ei.value) and "0x" in str(ei.value)


# --------------------------------------------------------------------------
# streaming semantics
# --------------------------------------------------------------------------


def test_loopback_one_sample_delay_2ch():
    rate, block = 20000.0, 1024
    # The paced clock generates what is written: the values are the claim here, not the timing.
    with DaqmxEmulator([pcie_6361()], clock="paced") as e, grpc.insecure_channel(e.address) as channel, \
            tasks(channel, "ao", "ai") as (ao, ai):
        configure_pair(ao, ai, rate, buf_blocks=16)
        assert ao.timing.samp_clk_rate == pytest.approx(100e6 / round(100e6 / rate))
        w = AnalogMultiChannelWriter(ao.out_stream)
        r = AnalogMultiChannelReader(ai.in_stream)
        written = [ramp(2, 0, 8 * block)]
        w.write_many_sample(written[0])
        ai.start()
        ao.start()
        got = []
        buf = np.zeros((2, block))
        for i in range(8):
            blk = ramp(2, (8 + i) * block, block)
            w.write_many_sample(blk)
            written.append(blk)
            assert r.read_many_sample(buf, block, timeout=2.0) == block
            got.append(buf.copy())
        ao.stop()
        ai.stop()
    ao_all = np.concatenate(written, axis=1)
    ai_all = np.concatenate(got, axis=1)
    n = ai_all.shape[1]
    assert np.all(ai_all[:, 0] == 0.0)  # before the first tick the outputs held 0 V
    assert np.max(np.abs(ai_all[:, 1:] - ao_all[:, : n - 1])) <= 0.5 * LSB + 1e-12
    # exactly the quantized AO values, shifted by one tick
    assert not np.allclose(ai_all[:, 1:], ao_all[:, 1:n], atol=0.5 * LSB)


def test_single_channel_task_write_and_read(emu, channel):
    with tasks(channel, "ao1", "ai1") as (ao, ai):
        configure_pair(ao, ai, 10000.0, n_ch=1)
        data = np.linspace(-5, 5, 2048)
        assert ao.write(data) == 2048
        ai.start()
        ao.start()
        out = np.array(ai.read(number_of_samples_per_channel=1024, timeout=2.0))
        assert out.shape == (1024,)
        assert out[0] == 0.0
        assert np.max(np.abs(out[1:] - data[:1023])) <= 0.5 * LSB + 1e-12


def test_underflow_when_writes_stop(emu, channel):
    rate, block = 50000.0, 512
    with tasks(channel, "ao", "ai") as (ao, ai):
        configure_pair(ao, ai, rate, buf_blocks=4, block=block)
        w = AnalogMultiChannelWriter(ao.out_stream)
        w.write_many_sample(np.zeros((2, 2 * block)))
        ai.start()
        ao.start()
        time.sleep(4 * block / rate + 0.1)  # buffer (2 blocks) long gone
        with pytest.raises(DaqError) as ei:
            w.write_many_sample(np.zeros((2, block)))
        assert ei.value.error_code == DAQmxErrors.GEN_STOPPED_TO_PREVENT_REGEN_OF_OLD_SAMPLES == -200290
        assert isinstance(ei.value, DaqWriteError) and ei.value.samps_per_chan_written == 0
        with pytest.raises(DaqError) as ei:  # latched until the task is stopped
            ao.is_task_done()
        assert ei.value.error_code == -200290
        # every written sample was generated, AI got them all, then the clock stopped
        assert ai.in_stream.avail_samp_per_chan == 2 * block
        ao.stop()
        ai.stop()
        # restart works after stop (the clock frozen meanwhile: a 20 ms buffer must not run dry on a slow host)
        emu.freeze_clock()
        w.write_many_sample(np.zeros((2, 2 * block)))
        ai.start()
        ao.start()
        w.write_many_sample(np.zeros((2, block)))
        # the 3 blocks written went on into the onboard FIFO (8191 samples): the host buffer is all free
        assert emu.state()["generated"] == 0 and ao.out_stream.space_avail == 4 * block
        emu.resume_clock()


def test_stall_causes_underflow(emu, channel):
    rate, block = 20000.0, 1024
    with tasks(channel, "ao", "ai") as (ao, ai):
        configure_pair(ao, ai, rate, buf_blocks=8, block=block)
        w = AnalogMultiChannelWriter(ao.out_stream)
        w.write_many_sample(np.zeros((2, 4 * block)))
        emu.freeze_clock()  # no tick until the next write has landed, however slow this host is
        ai.start()
        ao.start()
        w.write_many_sample(np.zeros((2, block)))  # fine: 5 blocks in the buffer
        emu.resume_clock()
        emu.stall(0.5)  # 10000 ticks > 5 blocks in the buffer
        t0 = time.monotonic()
        with pytest.raises(DaqError) as ei:
            w.write_many_sample(np.zeros((2, block)))
        assert time.monotonic() - t0 >= 0.4
        assert ei.value.error_code == -200290


def test_force_underflow_reported_on_next_write(emu, channel):
    with tasks(channel, "ao", "ai") as (ao, ai):
        configure_pair(ao, ai, 10000.0)
        w = AnalogMultiChannelWriter(ao.out_stream)
        w.write_many_sample(np.zeros((2, 4096)))
        ai.start()
        ao.start()
        emu.force_underflow("Dev1")
        with pytest.raises(DaqError) as ei:
            w.write_many_sample(np.zeros((2, 1024)))
        assert ei.value.error_code == -200290


def test_read_timeout_while_armed(emu, channel):
    with tasks(channel, "ao", "ai") as (ao, ai):
        configure_pair(ao, ai, 10000.0)
        ai.start()  # armed, AO never starts: no sample clock
        r = AnalogMultiChannelReader(ai.in_stream)
        buf = np.zeros((2, 100))
        t0 = time.monotonic()
        with pytest.raises(DaqReadError) as ei:
            r.read_many_sample(buf, 100, timeout=0.3)
        dt = time.monotonic() - t0
        assert ei.value.error_code == DAQmxErrors.SAMPLES_NOT_YET_AVAILABLE == -200284
        assert ei.value.samps_per_chan_read == 0
        assert 0.28 <= dt < 1.5


def test_partial_read_on_frozen_clock(emu, channel):
    with tasks(channel, "ao", "ai") as (ao, ai):
        configure_pair(ao, ai, 10000.0, buf_blocks=64)
        AnalogMultiChannelWriter(ao.out_stream).write_many_sample(np.ones((2, 20000)))
        ai.start()
        ao.start()
        time.sleep(0.05)
        emu.freeze_clock()
        avail = ai.in_stream.avail_samp_per_chan
        assert avail > 0
        buf = np.zeros((2, avail + 500))
        with pytest.raises(DaqReadError) as ei:
            AnalogMultiChannelReader(ai.in_stream).read_many_sample(buf, avail + 500, timeout=0.2)
        assert ei.value.error_code == -200284
        assert ei.value.samps_per_chan_read == avail
        assert np.all(np.abs(buf[:, 1:avail] - 1.0) <= 0.5 * LSB)  # partial data, channel layout kept
        assert np.all(buf[:, avail:] == 0.0)
        emu.resume_clock()


def test_write_timeout_when_buffer_full(emu, channel):
    with tasks(channel, "ao", "ai") as (ao, ai):
        configure_pair(ao, ai, 10000.0, buf_blocks=4)
        w = AnalogMultiChannelWriter(ao.out_stream)
        w.write_many_sample(np.zeros((2, 4096)))
        ai.start()
        ao.start()
        emu.freeze_clock()
        # The 4096 written went on into the onboard FIFO (8191): the FIFO's rest, then the host buffer.
        ahead = 4096 + 8191 - 4096 + emu.state()["generated"]
        w.write_many_sample(np.zeros((2, ahead)), timeout=0.2)
        assert ao.out_stream.space_avail == 0
        with pytest.raises(DaqWriteError) as ei:
            w.write_many_sample(np.zeros((2, 1024)), timeout=0.2)
        assert ei.value.error_code == DAQmxErrors.SAMPLES_CAN_NOT_YET_BE_WRITTEN == -200292
        assert ei.value.samps_per_chan_written == 0
        emu.resume_clock()


def test_ai_buffer_overflow():
    with DaqmxEmulator([pcie_6361()], time_scale=20.0) as e:
        ch = grpc.insecure_channel(e.address)
        with tasks(ch, "ao", "ai") as (ao, ai):
            configure_pair(ao, ai, 10000.0, regen=True, ai_buf=2048)
            ai.in_stream.input_buf_size = 2048
            AnalogMultiChannelWriter(ao.out_stream).write_many_sample(np.zeros((2, 1000)))
            ai.start()
            ao.start()
            time.sleep(0.05)  # 10000 device samples > 2048 buffer
            with pytest.raises(DaqError) as ei:
                AnalogMultiChannelReader(ai.in_stream).read_many_sample(np.zeros((2, 1024)), 1024, timeout=1.0)
            assert ei.value.error_code == DAQmxErrors.SAMPLES_NO_LONGER_AVAILABLE == -200279
        ch.close()


def test_start_with_empty_buffer_and_out_of_range_write(emu, channel):
    with tasks(channel, "ao") as (ao,):
        ao.ao_channels.add_ao_voltage_chan("Dev1/ao0:1", min_val=-5, max_val=5)
        ao.timing.cfg_samp_clk_timing(1000, sample_mode=AcquisitionType.CONTINUOUS, samps_per_chan=1000)
        ao.out_stream.regen_mode = RegenerationMode.DONT_ALLOW_REGENERATION
        with pytest.raises(DaqError) as ei:
            ao.start()
        assert ei.value.error_code == DAQmxErrors.OUTPUT_BUFFER_EMPTY
        with pytest.raises(DaqError) as ei:
            AnalogMultiChannelWriter(ao.out_stream).write_many_sample(np.full((2, 10), 7.0))
        assert ei.value.error_code == DAQmxErrors.INVALID_AO_DATA_WRITE


def test_second_hw_timed_ao_task_is_reserved(emu, channel):
    with tasks(channel, "ao_a", "ao_b") as (a, b):
        for t in (a, b):
            t.ao_channels.add_ao_voltage_chan("Dev1/ao0")
            t.timing.cfg_samp_clk_timing(1000, sample_mode=AcquisitionType.CONTINUOUS, samps_per_chan=1000)
            t.write(np.zeros(1000))
        a.start()
        with pytest.raises(DaqError) as ei:
            b.start()
        assert ei.value.error_code == DAQmxErrors.PAL_RESOURCE_RESERVED == -50103


def test_time_scale_runs_faster_than_real_time():
    with DaqmxEmulator([pcie_6361()], time_scale=10.0) as e:
        ch = grpc.insecure_channel(e.address)
        with tasks(ch, "ao", "ai") as (ao, ai):
            configure_pair(ao, ai, 10000.0, buf_blocks=16)
            AnalogMultiChannelWriter(ao.out_stream).write_many_sample(np.zeros((2, 16000)))
            ai.start()
            ao.start()
            t0 = time.monotonic()
            AnalogMultiChannelReader(ai.in_stream).read_many_sample(np.zeros((2, 10000)), 10000, timeout=5)
            assert time.monotonic() - t0 < 0.5  # 1 s of device time
        ch.close()


class HalfGain:
    """A custom backend: AI0 = 0.5 * AO1 delayed by one tick, AI1 = constant 1 V."""

    def __init__(self):
        self.last = np.zeros(2)
        self.calls = []

    def process(self, ao):
        self.calls.append(ao.shape)
        out = np.zeros((16, ao.shape[1]))
        prev = np.concatenate([self.last[:, None], ao[:, :-1]], axis=1)
        self.last = ao[:, -1].copy()
        out[0] = 0.5 * prev[1]
        out[1] = 1.0
        return out


def test_pluggable_backend():
    be = HalfGain()
    with DaqmxEmulator([pcie_6361()], backends={"Dev1": be}) as e:
        ch = grpc.insecure_channel(e.address)
        with tasks(ch, "ao", "ai") as (ao, ai):
            configure_pair(ao, ai, 10000.0)
            data = np.vstack([np.zeros(2048), np.linspace(-8, 8, 2048)])
            AnalogMultiChannelWriter(ao.out_stream).write_many_sample(data)
            ai.start()
            ao.start()
            buf = np.zeros((2, 1024))
            AnalogMultiChannelReader(ai.in_stream).read_many_sample(buf, 1024, timeout=2)
        ch.close()
    assert all(shape[0] == 2 for shape in be.calls)  # all device AO channels
    assert np.max(np.abs(buf[0, 1:] - 0.5 * data[1, :1023])) <= LSB
    assert np.allclose(buf[1], 1.0, atol=LSB)


def test_loopback_backend_noise_and_wiring():
    be = LoopbackBackend(2, 16, wiring={0: 1, 5: 0}, noise_std=0.01, seed=1)
    out = be.process(np.vstack([np.ones(1000), 2 * np.ones(1000)]))
    assert out.shape == (16, 1000)
    assert abs(out[0, 1:].mean() - 2.0) < 0.01 and abs(out[5, 1:].mean() - 1.0) < 0.01
    assert abs(out[0, 0]) < 0.05  # held 0 V before the first sample
    assert 0.005 < out[3].std() < 0.02
