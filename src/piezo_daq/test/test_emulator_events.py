"""The emulator's streaming RPCs (DAQmx events) through the real nidaqmx 1.7 client: every-N-samples, done and
sample-clock signal events, and the interceptor's work on streams (log, UNIMPLEMENTED, fault injection).

Every wait is for a condition with a generous deadline; the assertions are on counts and order only.
"""

from __future__ import annotations

import time

import grpc
import nidaqmx
import numpy as np
import pytest
from grpc_client_helpers import opts, tasks
from nidaqmx._stubs import nidaqmx_pb2 as pb
from nidaqmx._stubs import nidaqmx_pb2_grpc as pb_grpc
from nidaqmx.constants import AcquisitionType, EveryNSamplesEventType, RegenerationMode, Signal
from nidaqmx.error_codes import DAQmxErrors
from nidaqmx.errors import DaqError, RpcError
from piezo_daq.emulator import DaqmxEmulator, control, pcie_6361

DEADLINE_S = 30.0


def wait_for(condition, what: str, deadline_s: float = DEADLINE_S) -> None:
    """Poll ``condition()`` until true; fail naming ``what`` after ``deadline_s``."""
    end = time.monotonic() + deadline_s
    while not condition():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.005)


def answers(call) -> bool:
    """Whether ``call()`` gets through (False while the server is away)."""
    try:
        call()
    except (RpcError, DaqError):
        return False
    return True


def event_stream(channel, task, n_samples: int):
    """RegisterEveryNSamplesEvent (acquired into buffer) on ``task`` by the raw stub, registered when it returns."""
    stream = pb_grpc.NiDAQmxStub(channel).RegisterEveryNSamplesEvent(pb.RegisterEveryNSamplesEventRequest(
        task=task._handle, every_n_samples_event_type_raw=1, n_samples=n_samples), timeout=DEADLINE_S)
    stream.initial_metadata()
    return stream


# --------------------------------------------------------------------------
# the interceptor on streams
# --------------------------------------------------------------------------


def test_unimplemented_stream_answers_unimplemented_naming_it():
    with DaqmxEmulator([pcie_6361()], log_rpcs=True, unimplemented_rpcs=("RegisterEveryNSamplesEvent",)) as e, \
            grpc.insecure_channel(e.address) as channel:
        stream = pb_grpc.NiDAQmxStub(channel).RegisterEveryNSamplesEvent(pb.RegisterEveryNSamplesEventRequest(
            every_n_samples_event_type_raw=1, n_samples=10))
        with pytest.raises(grpc.RpcError) as ei:
            list(stream)
        assert ei.value.code() == grpc.StatusCode.UNIMPLEMENTED
        assert "nidaqmx_grpc.NiDAQmx/RegisterEveryNSamplesEvent" in ei.value.details()
        # nidaqmx sees it at registration, as from an NI server that lacks the method
        with nidaqmx.Task(grpc_options=opts(channel)) as t:
            t.ai_channels.add_ai_voltage_chan("Dev1/ai0")
            with pytest.raises(RpcError) as ei2:
                t.register_every_n_samples_acquired_into_buffer_event(10, lambda *a: 0)
            assert ei2.value.rpc_code == grpc.StatusCode.UNIMPLEMENTED
        streams = [r for r in e.rpc_log if r.method == "RegisterEveryNSamplesEvent"]
        assert [r.outcome for r in streams] == ["UNIMPLEMENTED", "UNIMPLEMENTED"]
        assert e.rpc_counts["RegisterEveryNSamplesEvent"] == 2
    with pytest.raises(ValueError, match="RegisterNothing"):
        DaqmxEmulator(unimplemented_rpcs=("RegisterNothing",))


# --------------------------------------------------------------------------
# the events, as nidaqmx's callbacks see them
# --------------------------------------------------------------------------


def finite_ai(task, rate: float, n: int) -> None:
    task.ai_channels.add_ai_voltage_chan("Dev1/ai0:1")
    task.timing.cfg_samp_clk_timing(rate, sample_mode=AcquisitionType.FINITE, samps_per_chan=n)


def test_every_n_acquired_fires_k_times_for_k_blocks_and_done_once(emu, channel):
    n_block, k_blocks = 100, 12
    calls, reads, done = [], [], []
    with tasks(channel, "ai") as (ai,):
        finite_ai(ai, 10_000.0, n_block * k_blocks)

        def every_n(handle, event_type, n_samples, data):
            calls.append((event_type, n_samples))
            reads.append(np.asarray(ai.read(number_of_samples_per_channel=n_samples)).shape)
            return 0

        ai.register_every_n_samples_acquired_into_buffer_event(n_block, every_n)
        ai.register_done_event(lambda handle, status, data: done.append(status) or 0)
        ai.start()
        wait_for(lambda: len(reads) == k_blocks and done, f"{k_blocks} every-N callbacks and the done event")
        ai.wait_until_done(timeout=DEADLINE_S)
        assert ai.is_task_done()
        ai.stop()
    assert calls == [(EveryNSamplesEventType.ACQUIRED_INTO_BUFFER.value, n_block)] * k_blocks
    assert reads == [(2, n_block)] * k_blocks  # 2 channels, N samples each: K*N in all
    assert done == [0]
    opened = [r for r in emu.rpc_log if r.method in ("RegisterEveryNSamplesEvent", "RegisterDoneEvent")]
    assert [(r.method, r.outcome, r.stream_end) for r in opened if not r.stream_end] == [
        ("RegisterEveryNSamplesEvent", "OK", False), ("RegisterDoneEvent", "OK", False)]
    wait_for(lambda: sum(r.stream_end for r in emu.rpc_log) == 2, "both streams to end after ClearTask")
    ends = {r.method: r.messages for r in emu.rpc_log if r.stream_end}
    assert ends == {"RegisterEveryNSamplesEvent": k_blocks, "RegisterDoneEvent": 1}
    assert emu.rpc_counts["RegisterEveryNSamplesEvent"] == emu.rpc_counts["RegisterDoneEvent"] == 1


def test_every_n_transferred_counts_a_finite_regenerated_generation(emu, channel):
    """Finite AO with regeneration (the default): 1000 samples written, 5000 generated, one event per 500."""
    n_block, n_total = 500, 5000
    calls, done = [], []
    with tasks(channel, "ao") as (ao,):
        ao.ao_channels.add_ao_voltage_chan("Dev1/ao0", min_val=-10, max_val=10)
        ao.timing.cfg_samp_clk_timing(20_000.0, sample_mode=AcquisitionType.FINITE, samps_per_chan=n_total)
        ao.register_every_n_samples_transferred_from_buffer_event(
            n_block, lambda handle, event_type, n_samples, data: calls.append((event_type, n_samples)) or 0)
        ao.register_done_event(lambda handle, status, data: done.append(status) or 0)
        ao.write(np.linspace(-1.0, 1.0, 1000), auto_start=False)
        ao.start()
        ao.wait_until_done(timeout=DEADLINE_S)
        assert ao.is_task_done()
        wait_for(lambda: len(calls) == n_total // n_block and done, "every transferred block and the done event")
        assert emu.state()["generated"] == n_total
        ao.stop()
    assert calls == [(EveryNSamplesEventType.TRANSFERRED_FROM_BUFFER.value, n_block)] * (n_total // n_block)
    assert done == [0]


def test_done_event_carries_the_underflow_and_not_an_explicit_stop(emu, channel):
    done = []
    with tasks(channel, "ao") as (ao,):
        ao.ao_channels.add_ao_voltage_chan("Dev1/ao0", min_val=-10, max_val=10)
        ao.timing.cfg_samp_clk_timing(1000.0, sample_mode=AcquisitionType.CONTINUOUS, samps_per_chan=4000)
        ao.out_stream.regen_mode = RegenerationMode.DONT_ALLOW_REGENERATION
        ao.register_done_event(lambda handle, status, data: done.append(status) or 0)
        for _ in range(2):  # the first run ends on an explicit stop: no event
            ao.write(np.zeros(4000), auto_start=False)
            ao.start()
            ao.stop()
        ao.write(np.zeros(4000), auto_start=False)
        ao.start()
        control(emu.address, "force_underflow")
        wait_for(lambda: done, "the done event of the underflow")
        with pytest.raises(DaqError) as ei:
            ao.is_task_done()
        assert ei.value.error_code == DAQmxErrors.GEN_STOPPED_TO_PREVENT_REGEN_OF_OLD_SAMPLES
        ao.stop()
    assert done == [DAQmxErrors.GEN_STOPPED_TO_PREVENT_REGEN_OF_OLD_SAMPLES.value]


def test_sample_clock_signal_event_once_per_tick(emu, channel):
    n_total = 300
    ticks, done = [], []
    with tasks(channel, "ai") as (ai,):
        finite_ai(ai, 10_000.0, n_total)
        ai.register_signal_event(Signal.SAMPLE_CLOCK, lambda handle, signal, data: ticks.append(signal) or 0)
        ai.register_done_event(lambda handle, status, data: done.append(status) or 0)
        ai.start()
        wait_for(lambda: len(ticks) == n_total and done, f"{n_total} sample clock events and the done event")
        ai.stop()
        with pytest.raises(DaqError) as ei:
            ai.register_signal_event(Signal.SAMPLE_CLOCK, lambda *a: 0)
        assert ei.value.error_code == DAQmxErrors.SIGNAL_EVENT_ALREADY_REGISTERED
    assert ticks == [Signal.SAMPLE_CLOCK.value] * n_total
    assert done == [0]


def test_registration_errors_are_the_cards(emu, channel):
    with tasks(channel, "ai", "ao") as (ai, ao):
        finite_ai(ai, 1000.0, 100)
        ai.register_every_n_samples_acquired_into_buffer_event(10, lambda *a: 0)
        with pytest.raises(DaqError) as ei:
            ai.register_every_n_samples_acquired_into_buffer_event(10, lambda *a: 0)
        assert ei.value.error_code == DAQmxErrors.EVERY_N_SAMPS_ACQ_INTO_BUFFER_EVENT_ALREADY_REGISTERED
        with pytest.raises(DaqError) as ei:
            ai.register_every_n_samples_transferred_from_buffer_event(10, lambda *a: 0)
        assert ei.value.error_code == DAQmxErrors.EVERY_N_SAMPS_TRANSFERRED_FROM_BUFFER_NOT_FOR_INPUT
        ai.start()
        with pytest.raises(DaqError) as ei:
            ai.register_done_event(lambda *a: 0)
        assert ei.value.error_code == DAQmxErrors.CANNOT_REGISTER_DA_QMX_SOFTWARE_EVENT_WHILE_TASK_IS_RUNNING
        ai.stop()
        ai.register_every_n_samples_acquired_into_buffer_event(10, None)  # unregistered: may register again
        ai.register_every_n_samples_acquired_into_buffer_event(20, lambda *a: 0)
        ao.ao_channels.add_ao_voltage_chan("Dev1/ao0")
        with pytest.raises(DaqError) as ei:
            ao.register_signal_event(Signal.COUNTER_OUTPUT_EVENT, lambda *a: 0)
        assert ei.value.error_code == \
            DAQmxErrors.DA_QMX_SIGNAL_EVENT_TYPE_NOT_SUPPORTED_BY_CHAN_TYPES_OR_DEVICES_IN_TASK
    refused = [r.outcome for r in emu.rpc_log
               if r.method.startswith("Register") and not r.stream_end and r.outcome != "OK"]
    assert refused == ["DAQmx -200966", "DAQmx -200965", "DAQmx -200960", "DAQmx -200987"]


# --------------------------------------------------------------------------
# fault injection reaches the streams
# --------------------------------------------------------------------------


def test_stall_holds_back_the_events_and_loses_none(emu, channel):
    """The samples are acquired during the stall (the clock runs on): every event arrives after it, in order."""
    n_block, k_blocks = 100, 5
    received = []  # (time.monotonic(), n_samples): the emulator runs in this process, on the same clock
    with tasks(channel, "ai") as (ai,):
        finite_ai(ai, 10_000.0, n_block * k_blocks)
        ai.register_every_n_samples_acquired_into_buffer_event(
            n_block, lambda handle, event_type, n, data: received.append((time.monotonic(), n)) or 0)
        control(emu.address, "freeze_clock")  # no sample before the stall is in place
        ai.start()
        stall_s = 1.5
        stall_end = time.monotonic() + stall_s  # the stall lasts at least until then
        control(emu.address, "stall", seconds=stall_s)
        control(emu.address, "resume_clock")
        wait_for(lambda: len(received) == k_blocks, f"{k_blocks} events after the stall")
        assert [n for _, n in received] == [n_block] * k_blocks
        assert min(t for t, _ in received) >= stall_end
        ai.stop()


def continuous_ai(task) -> None:
    """``Dev1/ai0`` continuous at 10 kS/s, a 1000-sample buffer (a multiple of the streams' N = 100)."""
    task.ai_channels.add_ai_voltage_chan("Dev1/ai0")
    task.timing.cfg_samp_clk_timing(10_000.0, sample_mode=AcquisitionType.CONTINUOUS, samps_per_chan=1000)


def stream_error(stream) -> grpc.StatusCode:
    """Read ``stream`` until it ends, which must be with an error; its status code."""
    with pytest.raises(grpc.RpcError) as ei:
        for _ in stream:
            pass
    return ei.value.code()


def test_unavailable_ends_a_running_stream(emu, channel):
    with tasks(channel, "ai") as (ai,):
        continuous_ai(ai)
        stream = event_stream(channel, ai, 100)
        ai.start()
        first = [next(stream).n_samples for _ in range(3)]
        control(emu.address, "set_unavailable", flag=True)
        code = stream_error(stream)
        assert code == grpc.StatusCode.UNAVAILABLE
        control(emu.address, "set_unavailable", flag=False)
        ai.stop()
    assert first == [100, 100, 100]
    end = [r for r in emu.rpc_log if r.stream_end]
    assert [r.outcome for r in end] == ["UNAVAILABLE"]
    assert end[0].messages >= 3


def test_dropped_connection_ends_a_running_stream(emu, channel):
    with tasks(channel, "ai") as (ai,):
        continuous_ai(ai)
        stream = event_stream(channel, ai, 100)
        ai.start()
        assert [next(stream).n_samples for _ in range(2)] == [100, 100]
        control(emu.address, "drop_connection", restore_after_s=0.2)
        code = stream_error(stream)
        assert code in (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.CANCELLED)
        # the task lived on: once the server is back, the same session answers
        wait_for(lambda: answers(ai.stop), "the connection to be restored")


def test_overflow_reaches_the_done_event_and_reset_ends_the_streams(emu, channel):
    done = []
    with tasks(channel, "ai") as (ai,):
        continuous_ai(ai)
        ai.register_done_event(lambda handle, status, data: done.append(status) or 0)
        ai.start()
        control(emu.address, "force_overflow")
        wait_for(lambda: done, "the done event of the overflow")
        control(emu.address, "reset")  # every task cleared, as NI's ResetServer: the stream ends
        wait_for(lambda: any(r.stream_end for r in emu.rpc_log), "the done event's stream to end")
    assert done == [DAQmxErrors.SAMPLES_NO_LONGER_AVAILABLE.value]
    assert [(r.method, r.outcome, r.messages) for r in emu.rpc_log if r.stream_end] == [("RegisterDoneEvent", "OK", 1)]
