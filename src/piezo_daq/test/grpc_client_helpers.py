"""What the emulator tests do through the real nidaqmx client: sessions, task pairs, an AO/AI pair on one clock."""

from __future__ import annotations

import contextlib

import nidaqmx
import numpy as np
from nidaqmx.constants import AcquisitionType, RegenerationMode, TerminalConfiguration
from nidaqmx.errors import DaqError, RpcError

LSB = 20.0 / 65536  # one code of the card's 16-bit converters over +-10 V


def opts(channel, name: str = "", **kw) -> nidaqmx.GrpcSessionOptions:
    return nidaqmx.GrpcSessionOptions(grpc_channel=channel, session_name=name, **kw)


@contextlib.contextmanager
def tasks(channel, *names):
    made = [nidaqmx.Task(n, grpc_options=opts(channel, n)) for n in names]
    try:
        yield made
    finally:
        for t in made:
            with contextlib.suppress(DaqError, RpcError):
                t.close()


def configure_pair(ao, ai, rate, buf_blocks=8, block=1024, n_ch=2, ai_buf=None, regen=False, device="Dev1"):
    ao.ao_channels.add_ao_voltage_chan(
        f"{device}/ao0:{n_ch - 1}" if n_ch > 1 else f"{device}/ao0", min_val=-10, max_val=10
    )
    ao.timing.cfg_samp_clk_timing(rate, sample_mode=AcquisitionType.CONTINUOUS, samps_per_chan=buf_blocks * block)
    ao.out_stream.regen_mode = (
        RegenerationMode.ALLOW_REGENERATION if regen else RegenerationMode.DONT_ALLOW_REGENERATION
    )
    ai.ai_channels.add_ai_voltage_chan(
        f"{device}/ai0:{n_ch - 1}" if n_ch > 1 else f"{device}/ai0",
        terminal_config=TerminalConfiguration.DIFF,
        min_val=-10,
        max_val=10,
    )
    ai.timing.cfg_samp_clk_timing(
        rate,
        source=f"/{device}/ao/SampleClock",
        sample_mode=AcquisitionType.CONTINUOUS,
        samps_per_chan=ai_buf or 64 * block,
    )
    ai.triggers.start_trigger.cfg_dig_edge_start_trig(f"/{device}/ao/StartTrigger")


def ramp(n_ch, start, n, scale=1e-3):
    k = start + np.arange(n)
    return np.vstack([((k * (i + 1) * 7919) % 20001 - 10000) * scale * 0.9 for i in range(n_ch)]) / 10.0
