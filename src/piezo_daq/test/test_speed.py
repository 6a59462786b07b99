"""The stream's fast paths and the benchmark that measures them: read replies as wire bytes, ring reads, the search."""

from __future__ import annotations

import numpy as np
import pytest
from nidaqmx._stubs import nidaqmx_pb2 as pb
from piezo_daq.bench import _search, block_for_rate, card_max_rate_hz, confirmation_ladder, emulator_alone
from piezo_daq.daqmx_io import DaqmxDevice
from piezo_daq.device_seam import DeviceFault
from piezo_daq.emulator import DaqmxEmulator, pcie_6361
from piezo_daq.emulator.servicer import packed_doubles
from piezo_daq.parameters import driver_settings
from piezo_model.parameters import defaults

DAC_STEP_V = 20.0 / 65536  # one code of the 16-bit converters over +-10 V: written and read back exactly


def settings(**kw):
    v = defaults("daq_driver")
    v.update(kw)
    return driver_settings(v)


@pytest.fixture
def paced_emu():
    e = DaqmxEmulator([pcie_6361()], clock="paced")  # a wire from AO k to AI k, one sample late
    e.start()
    yield e
    e.stop()


def test_a_read_reply_built_from_wire_bytes_is_the_one_built_from_floats():
    rng = np.random.default_rng(7)
    # Lengths on both sides of the varint's byte boundaries (16 and 2048 doubles: 128 and 16384 bytes).
    for n in (0, 1, 15, 16, 2047, 2048, 300_000):
        values = rng.normal(size=n) * 10.0 ** rng.integers(-300, 300, size=n)
        values[: min(n, 3)] = [-0.0, np.inf, 5e-324][: min(n, 3)]
        slow = pb.ReadAnalogF64Response(status=-200284, read_array=values.tolist(), samps_per_chan_read=n)
        fast = pb.ReadAnalogF64Response(status=-200284, samps_per_chan_read=n)
        fast.MergeFromString(packed_doubles(2, values))
        assert fast.SerializeToString() == slow.SerializeToString()
        assert np.array_equal(np.array(fast.read_array), values)


def test_two_axes_stream_in_one_write_per_block_and_reads_that_wrap_the_ring_lose_nothing(paced_emu):
    block = 512
    s = settings(grpc_address=paced_emu.address, block_size=block, prefill_blocks=2, axes=["/x", "/y"],
                 ao_channel="ao0:1", ai_channel="ai0:1")
    ring = s.ai_buffer_samples
    n_blocks = ring // block + 40  # the AI ring wraps, at a block boundary and (prefill: one block ahead) inside one
    codes = np.arange(n_blocks * block + 2 * block)
    ao = np.stack([(codes % 20_000 - 10_000), (7 * codes) % 20_000 - 10_000]) * DAC_STEP_V
    dev = DaqmxDevice(s, "speed")
    dev.open()
    calls0 = paced_emu.rpc_counts["WriteAnalogF64"]
    dev.start(ao[:, :2 * block])
    got, out = [], np.zeros((2, block))
    for k in range(n_blocks):
        dev.write(ao[:, (k + 2) * block:(k + 3) * block])
        assert dev.read(out, block) == block
        got.append(out.copy())
    writes = paced_emu.rpc_counts["WriteAnalogF64"] - calls0
    dev.stop()
    dev.close()
    ai = np.concatenate(got, axis=1)
    assert writes == n_blocks + 1  # the prefill, then one write per block for both axes
    assert ai.shape == (2, n_blocks * block) and n_blocks * block > ring
    assert np.all(ai[:, 0] == 0.0)
    assert np.array_equal(ai[:, 1:], ao[:, :n_blocks * block - 1])  # AI n is AO n - 1, every sample once, in order


def test_the_bench_block_grows_with_the_rate_and_its_search_brackets_the_limit():
    assert [block_for_rate(r) for r in (10_000, 63_000, 250_000, 500_000, 1e6, 1.3e6, 1e8)] == \
        [1024, 4096, 16384, 32768, 65536, 131072, 1 << 20]  # a block period of at least 64 ms
    assert confirmation_ladder(1.3e6, 500_000.0) == [1.3e6, 806_000.0, 500_000.0]
    assert confirmation_ladder(600_000.0, 500_000.0) == [600_000.0, 548_000.0, 500_000.0]
    assert confirmation_ladder(400_000.0, 500_000.0) == [400_000.0] and confirmation_ladder(None, 1.0) == []
    assert card_max_rate_hz(1) == 2.0e6 and card_max_rate_hz(2) == 5.0e5  # AI: 2 MS/s alone, 1 MS/s shared
    tried = []

    def trial(rate):
        tried.append(rate)
        return {"ok": rate <= 1.3e6}

    lo, hi = _search(trial, 500_000.0, 2.0e6, 0.1)
    assert tried[:3] == [500_000.0, 1.0e6, 2.0e6]
    assert lo <= 1.3e6 < hi and hi / lo <= 1.1
    tried.clear()
    lo, hi = _search(trial, 500_000.0, 4.0e5, 0.1)  # capped below the start: one trial at the cap
    assert (lo, hi, tried) == (4.0e5, None, [4.0e5])
    tried.clear()
    lo, hi = _search(lambda rate: trial(rate) if rate < 300_000 else {"ok": False}, 1.0e6, 2.0e6, 0.1)
    assert tried[0] == 250_000.0 and lo < 300_000 <= hi and hi / lo <= 1.1  # the start failed: down, then bisect


def test_the_card_refuses_a_rate_beyond_the_benchs_cap_on_two_axes(paced_emu):
    for rate, refused in ((card_max_rate_hz(2), False), (1.01 * card_max_rate_hz(2), True)):
        s = settings(grpc_address=paced_emu.address, sample_rate_hz=rate, block_size=4096, axes=["/x", "/y"],
                     ao_channel="ao0:1", ai_channel="ai0:1")
        dev = DaqmxDevice(s, "cap")
        dev.open()
        try:
            if refused:
                with pytest.raises(DeviceFault) as err:
                    dev.start(np.zeros((2, 4 * 4096)))
                assert err.value.code == -200077 and err.value.kind == "device_error"  # an unsupported rate
            else:
                dev.start(np.zeros((2, 4 * 4096)))
                dev.stop()
        finally:
            dev.close()


def test_the_emulator_alone_moves_blocks_through_a_trivial_client():
    r = emulator_alone(63_000.0, 1024, axes=2, seconds=0.3)
    assert r["blocks"] >= 3 and r["axes"] == 2 and r["block_size"] == 1024
    assert r["samples_per_s"] > 0 and r["write_us"] > 0 and r["read_us"] > 0
    assert r["samples_per_s"] <= r["blocks"] * 1024 / 0.3  # samples over at least the 0.3 s it ran


def test_the_search_confirms_down_its_ladder_and_sets_each_rate_beside_the_emulator_alone(monkeypatch):
    from piezo_daq import bench

    alone_sps = iter([2.0e6, 3.0e6, 1.0e6, 4.0e6, 5.0e6, 6.0e6, 7.0e6, 8.0e6])
    runs = []

    def alone(rate, block, axes, seconds, emulator_args):
        runs.append(("alone", rate, block))
        return {"samples_per_s": next(alone_sps)}

    def trial(rate, seconds, block, prefill, emulator_args, axes):
        runs.append(("driver", rate, block, seconds))
        # Short trials pass up to 1 MS/s; a long one only at the start rate (a loaded machine).
        ok = rate <= 1.0e6 if seconds < 60 else rate <= 500_000
        return {"ok": ok, "others_cpu_pct": 0.0, "rate_hz": rate, "block_size": block, "load": 1.5}

    monkeypatch.setattr(bench, "emulator_alone", alone)
    monkeypatch.setattr(bench, "stream_trial", trial)
    out = bench.sustained_rate(start_hz=500_000.0, max_hz=1.0e6, confirm_hz=None, tolerance=0.1)
    assert [r[0] for r in runs] == ["alone", "driver"] * 5  # every driver trial right after the emulator alone
    assert [r[1] for r in runs[1::2]] == [500_000.0, 1.0e6, 1.0e6, 707_000.0, 500_000.0]  # cap, then the ladder
    assert out["highest_sustained_hz"] == 500_000.0 and out["block_size_at_best"] == 32768
    assert out["emulator_alone_sps"] == 5.0e6 and out["ratio"] == 0.1  # the run before the confirmation
    assert out["emulator_alone_runs"] == 2 and out["emulator_alone_median_sps"] == 3.5e6  # 32768-sample runs
