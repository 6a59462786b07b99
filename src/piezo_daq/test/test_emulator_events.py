"""The emulator's streaming RPCs (DAQmx events) through the real nidaqmx 1.7 client: every-N-samples, done and
sample-clock signal events, and the interceptor's work on streams (log, UNIMPLEMENTED, fault injection).

Every wait is for a condition with a generous deadline; the assertions are on counts and order only.
"""

from __future__ import annotations

import time

import grpc
import nidaqmx
import pytest
from grpc_client_helpers import opts
from nidaqmx._stubs import nidaqmx_pb2 as pb
from nidaqmx._stubs import nidaqmx_pb2_grpc as pb_grpc
from nidaqmx.errors import RpcError
from piezo_daq.emulator import DaqmxEmulator, pcie_6361

DEADLINE_S = 30.0


def wait_for(condition, what: str, deadline_s: float = DEADLINE_S) -> None:
    """Poll ``condition()`` until true; fail naming ``what`` after ``deadline_s``."""
    end = time.monotonic() + deadline_s
    while not condition():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.005)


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
