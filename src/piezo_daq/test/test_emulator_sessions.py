"""The emulator behind NI's gRPC protocol (real nidaqmx client, in this process): sessions, lost connections, the
RPC log, and what the driver relies on (a bounded hung call, fault injection, the paced clock, the plant)."""

from __future__ import annotations

import time

import grpc
import nidaqmx
import nidaqmx.system
import numpy as np
import pytest
import session_pb2
from grpc_client_helpers import LSB, configure_pair, opts, tasks
from nidaqmx._stubs import nidaqmx_pb2 as pb
from nidaqmx._stubs import nidaqmx_pb2_grpc as pb_grpc
from nidaqmx.error_codes import DAQmxErrors
from nidaqmx.errors import DaqError, RpcError
from nidaqmx.grpc_session_options import SessionInitializationBehavior
from nidaqmx.stream_readers import AnalogMultiChannelReader
from nidaqmx.stream_writers import AnalogMultiChannelWriter
from piezo_daq.emulator import DaqmxEmulator, pcie_6361

# --------------------------------------------------------------------------
# sessions and connection faults
# --------------------------------------------------------------------------


def test_session_semantics(emu, channel):
    with pytest.raises(DaqError):  # client-side check: session name must equal task name
        nidaqmx.Task("a", grpc_options=opts(channel, "b"))
    t1 = nidaqmx.Task("shared", grpc_options=opts(channel, "shared"))
    t2 = nidaqmx.Task("shared", grpc_options=opts(channel, "shared"))  # AUTO: attaches, no DUPLICATE_TASK
    assert t2._close_on_exit is False and t1._close_on_exit is True
    t1.ao_channels.add_ao_voltage_chan("Dev1/ao0")
    assert t2.channel_names == ["Dev1/ao0"]  # same server-side task
    with pytest.raises(RpcError) as ei:
        nidaqmx.Task(
            "shared",
            grpc_options=opts(
                channel, "shared", initialization_behavior=SessionInitializationBehavior.INITIALIZE_SERVER_SESSION
            ),
        )
    assert ei.value.rpc_code == grpc.StatusCode.ALREADY_EXISTS
    with pytest.raises(RpcError) as ei:
        nidaqmx.Task(
            "ghost",
            grpc_options=opts(
                channel, "ghost", initialization_behavior=SessionInitializationBehavior.ATTACH_TO_SERVER_SESSION
            ),
        )
    assert ei.value.rpc_code == grpc.StatusCode.FAILED_PRECONDITION
    t2.close()  # close() of an attached task clears the server task for both
    assert sorted(emu.model.sessions) == []
    with pytest.raises(DaqError) as ei:
        _ = t1.channel_names
    assert ei.value.error_code == DAQmxErrors.INVALID_TASK
    t1._handle = None  # already cleared
    anon = nidaqmx.Task(grpc_options=opts(channel))
    assert anon.name.startswith("_unnamedTask<")
    anon.close()


def test_unavailable_and_dropped_connection(emu, channel):
    with tasks(channel, "ao", "ai") as (ao, ai):
        configure_pair(ao, ai, 10000.0, buf_blocks=4)
        w = AnalogMultiChannelWriter(ao.out_stream)
        w.write_many_sample(np.zeros((2, 2048)))
        ai.start()
        ao.start()
        emu.set_unavailable(True)
        with pytest.raises(RpcError) as ei:
            w.write_many_sample(np.zeros((2, 1024)))
        assert ei.value.rpc_code == grpc.StatusCode.UNAVAILABLE
        emu.set_unavailable(False)
        emu.drop_connection()
        t0 = time.monotonic()
        with pytest.raises(RpcError) as ei:
            w.write_many_sample(np.zeros((2, 1024)))
        assert ei.value.rpc_code == grpc.StatusCode.UNAVAILABLE
        assert time.monotonic() - t0 < 2.0
        time.sleep(0.3)  # the device keeps running without its client
        emu.restore_connection()
        deadline = time.monotonic() + 5
        while True:  # the channel reconnects after its backoff
            try:
                ao2 = nidaqmx.Task("ao", grpc_options=opts(channel, "ao"))
                break
            except RpcError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        assert ao2._close_on_exit is False  # re-attached to the orphaned, still existing task
        with pytest.raises(DaqError) as ei:
            AnalogMultiChannelWriter(ao2.out_stream).write_many_sample(np.zeros((2, 1024)))
        assert ei.value.error_code == -200290  # it underflowed while we were away


def test_blocked_read_fails_fast_when_server_dies(emu, channel):
    with tasks(channel, "ao", "ai") as (ao, ai):
        configure_pair(ao, ai, 10000.0)
        ai.start()  # armed, never triggered: the read blocks in the server
        import threading

        res = {}

        def reader():
            t0 = time.monotonic()
            try:
                AnalogMultiChannelReader(ai.in_stream).read_many_sample(np.zeros((2, 10)), 10, timeout=10.0)
            except Exception as err:  # noqa: BLE001
                res["err"] = err
            res["dt"] = time.monotonic() - t0

        th = threading.Thread(target=reader)
        th.start()
        time.sleep(0.3)
        emu.drop_connection()
        th.join(5)
        assert not th.is_alive()
        assert isinstance(res["err"], RpcError)
        assert res["err"].rpc_code in (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.CANCELLED)
        assert res["dt"] < 2.0


# --------------------------------------------------------------------------
# RPC log and the demo client
# --------------------------------------------------------------------------


def test_rpc_log_records_methods_and_attribute_names(emu, channel):
    with tasks(channel, "ao", "ai") as (ao, ai):
        configure_pair(ao, ai, 63000.0)
    log = [str(r) for r in emu.rpc_log]
    assert any("SetWriteAttributeInt32" in line and "WRITE_ATTRIBUTE_REGEN_MODE(0x1453)" in line for line in log)
    assert any(line.startswith("CfgSampClkTiming(task='ai', source='/Dev1/ao/SampleClock'") for line in log)
    assert any("CfgDigEdgeStartTrig" in line and "/Dev1/ao/StartTrigger" in line for line in log)
    assert emu.rpc_counts["ClearTask"] == 2


def test_raw_session_message_roundtrip(emu, channel):
    stub = pb_grpc.NiDAQmxStub(channel)
    r = stub.CreateTask(pb.CreateTaskRequest(session_name=""))
    assert r.new_session_initialized and r.task.name
    stub.ClearTask(pb.ClearTaskRequest(task=session_pb2.Session(name=r.task.name)))
    with pytest.raises(grpc.RpcError) as ei:
        stub.ClearTask(pb.ClearTaskRequest(task=session_pb2.Session(name=r.task.name)))
    assert dict(ei.value.trailing_metadata())["ni-error"] == str(DAQmxErrors.INVALID_TASK.value)


# --------------------------------------------------------------------------
# what the driver relies on beyond the prototype
# --------------------------------------------------------------------------


def test_rpc_policy_bounds_a_hung_call_and_the_control_service_injects_faults(emu):
    from piezo_daq.daqmx_io import open_channel
    from piezo_daq.emulator import control

    ch, raw, policy = open_channel(emu.address, rpc_timeout_s=0.5)
    with nidaqmx.Task("ao", grpc_options=opts(ch, "ao")) as ao:
        ao.ao_channels.add_ao_voltage_chan("Dev1/ao0")
        control(emu.address, "stall", seconds=2.0)
        t0 = time.monotonic()
        with pytest.raises(RpcError) as ei:
            _ = ao.channel_names
        assert ei.value.rpc_code == grpc.StatusCode.DEADLINE_EXCEEDED
        assert time.monotonic() - t0 < 1.9  # bounded by the policy, not by the stall
        time.sleep(2.0)
    assert policy.counts["CreateTask"] == 1
    assert control(emu.address, "state")["underflows"] == 0
    with pytest.raises(RuntimeError, match="no AO generation running"):
        control(emu.address, "force_underflow")
    raw.close()


def test_paced_clock_through_nidaqmx_generates_on_data():
    with DaqmxEmulator([pcie_6361()], clock="paced") as e:
        ch = grpc.insecure_channel(e.address)
        with tasks(ch, "ao", "ai") as (ao, ai):
            configure_pair(ao, ai, 63000.0, n_ch=1)
            w = AnalogMultiChannelWriter(ao.out_stream)
            r = AnalogMultiChannelReader(ai.in_stream)
            w.write_many_sample(np.full((1, 2048), 819 * LSB))
            ai.start()
            ao.start()
            time.sleep(0.3)  # a wall-clock card would have underflowed long ago
            buf = np.zeros((1, 2048))
            assert r.read_many_sample(buf, 2048, timeout=0.5) == 2048
            w.write_many_sample(np.full((1, 1024), -1638 * LSB))
            assert r.read_many_sample(buf[:, :1024], 1024, timeout=0.5) == 1024
            assert buf[0, 0] == 819 * LSB and np.all(buf[0, 1:1024] == -1638 * LSB)
        ch.close()
        assert e.model.underflows == 0


def test_the_plant_backend_answers_in_sensor_volts_through_nidaqmx():
    from piezo_daq.emulator.cli import build_emulator

    e = build_emulator(overrides={"tube_sim": {"sensor_noise_rms": 0.0, "hysteresis_enabled": False}},
                       sensor_gain_um_per_v=0.5, sensor_offset_um=1.0)
    e.start()
    try:
        ch = grpc.insecure_channel(e.address)
        with tasks(ch, "ao", "ai") as (ao, ai):
            configure_pair(ao, ai, 63000.0, n_ch=1, buf_blocks=64)
            AnalogMultiChannelWriter(ao.out_stream).write_many_sample(np.full((1, 63000), 1.0))
            ai.start()
            ao.start()
            buf = np.zeros((1, 32768))
            AnalogMultiChannelReader(ai.in_stream).read_many_sample(buf, 32768, timeout=5.0)
        ch.close()
    finally:
        e.stop()
    # 1 V in, voltage drive: Table 1's DC gain after the transient; AI = (position - 1 um) / (0.5 um/V)
    from piezo_model.lti import load_model

    dc_um = load_model("table1_voltage").dc_gain()
    assert buf[0, 0] == pytest.approx(-2.0, abs=LSB)  # at rest: 0 um -> -2 V
    assert np.mean(buf[0, -2000:]) == pytest.approx((dc_um - 1.0) / 0.5, rel=2e-3)
