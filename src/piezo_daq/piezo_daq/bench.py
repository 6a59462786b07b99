"""Driver + emulator throughput, next to the emulator alone: the highest rate streamed with zero underflows.

Pure Python, no ROS. Two measurements, taken side by side (each driver trial right after an
emulator-alone run at the same rate, block size and axes, so that both see the same background load):

- :func:`emulator_alone`: the pair's limit. A trivial client (the ``nidaqmx`` gRPC client: write one
  block, read one block, nothing else) against ``daq_emulator`` with a data-paced clock (every written
  sample is generated at once, through the amplifier and tube), as fast as it goes: samples per second
  and channel that the client library, gRPC and the emulator can move.
- :func:`stream_trial`: the driver's own I/O path, :class:`~piezo_daq.driver_core.DriverCore` on a
  :class:`~piezo_daq.daqmx_io.DaqmxDevice` (the real ``nidaqmx`` client over gRPC), against
  ``daq_emulator`` in its own process with its sample clock on wall time. A producer thread feeds
  ``amplifier_input`` blocks on the wall clock, ``lead_s`` ahead, as the real-time generator does. A
  trial passes when, over its whole length, the card did not underflow (no fault) and no block was held
  (every block was there when its turn came), and every written block was measured.

The block size grows with the rate (:func:`block_for_rate`: a block period of at least 64 ms; the driver
keeps ``prefill_blocks`` (4) blocks in the card's buffer, which then hold at least 0.26 s), and the
search stays within what the card makes (:func:`card_max_rate_hz`; the emulator refuses more, as the
card does). :func:`sustained_rate` starts at ``start_hz``, doubles until a trial fails, bisects to
``tolerance``, then confirms the best rate with a ``confirm_s`` trial, or one below it (at most three
rates down to ``start_hz``: a loaded machine fails long trials more often), and ``confirm_hz`` (63 kS/s in
1024-sample blocks, by default). What is left out here is ROS: the driver node's subscription and
publication cost (the graph benchmark has it).

``python -m piezo_daq.bench [--quick] [--axes N]`` prints the result as JSON; ``make bench`` calls
:func:`sustained_rate` for one axis and for two.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import threading
import time

import numpy as np
from piezo_model.parameters import defaults

from piezo_daq.daqmx_io import DaqmxDevice
from piezo_daq.driver_core import DriverCore
from piezo_daq.emulator.process import EmulatorProcess
from piezo_daq.emulator.spec import pcie_6361
from piezo_daq.parameters import driver_settings

__all__ = ["block_for_rate", "card_max_rate_hz", "confirmation_ladder", "emulator_alone", "stream_trial",
           "sustained_rate", "trial_passed"]


def _cpu_s() -> float:
    t = os.times()
    return t.user + t.system


def _machine_busy_s() -> float:
    """CPU seconds the whole machine (all cores, all processes) has been busy since boot."""
    with open("/proc/stat") as f:
        fields = [int(x) for x in f.readline().split()[1:]]
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)
    return (sum(fields[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def _load() -> float:
    """The 1-minute load average (what ``uptime`` prints first), next to every figure."""
    return round(os.getloadavg()[0], 2)


def block_for_rate(rate_hz: float, block_period_s: float = 0.064, smallest: int = 1024, largest: int = 1 << 20) -> int:
    """The smallest power of two of at least ``rate_hz * block_period_s`` samples, within ``[smallest, largest]``.

    Per block the driver makes two calls (one write for all axes, one read) whatever its size, and each
    costs a few hundred microseconds on a loaded host: at high rates, large blocks keep the calls few.
    """
    n = 2 ** int(np.ceil(np.log2(max(1.0, rate_hz * block_period_s)) - 1e-9))
    return int(min(max(n, smallest), largest))


def card_max_rate_hz(axes: int = 1) -> float:
    """The highest rate per channel a PCIe-6361 makes with ``axes`` AO channels and as many AI channels.

    The AO limit (2.86 MS/s) and the AI one: 2 MS/s on one channel, 1 MS/s over all channels of a
    task, as the emulator's :class:`~piezo_daq.emulator.spec.DeviceSpec` models them.
    """
    spec = pcie_6361()
    ai = spec.ai_max_single_chan_rate if axes == 1 else spec.ai_max_multi_chan_rate / axes
    return float(min(spec.ao_max_rate, ai))


def _trivial_tasks(address: str, rate_hz: float, block_size: int, axes: int):
    """The trivial client's AO task and AI task on its clock, and a writer and reader (shape checks off)."""
    import grpc
    import nidaqmx
    from nidaqmx.constants import AcquisitionType, RegenerationMode
    from nidaqmx.stream_readers import AnalogMultiChannelReader
    from nidaqmx.stream_writers import AnalogMultiChannelWriter

    channel = grpc.insecure_channel(address, options=[("grpc.max_receive_message_length", 64 << 20),
                                                      ("grpc.max_send_message_length", 64 << 20)])
    ao = nidaqmx.Task("alone_ao", grpc_options=nidaqmx.GrpcSessionOptions(grpc_channel=channel,
                                                                          session_name="alone_ao"))
    ai = nidaqmx.Task("alone_ai", grpc_options=nidaqmx.GrpcSessionOptions(grpc_channel=channel,
                                                                          session_name="alone_ai"))
    span = f"0:{axes - 1}" if axes > 1 else "0"
    ao.ao_channels.add_ao_voltage_chan(f"Dev1/ao{span}", min_val=-10.0, max_val=10.0)
    ai.ai_channels.add_ai_voltage_chan(f"Dev1/ai{span}", min_val=-10.0, max_val=10.0)
    ao.timing.cfg_samp_clk_timing(rate_hz, sample_mode=AcquisitionType.CONTINUOUS, samps_per_chan=8 * block_size)
    ao.out_stream.regen_mode = RegenerationMode.DONT_ALLOW_REGENERATION
    ai.timing.cfg_samp_clk_timing(rate_hz, source="/Dev1/ao/SampleClock", sample_mode=AcquisitionType.CONTINUOUS,
                                  samps_per_chan=64 * block_size)
    ai.triggers.start_trigger.cfg_dig_edge_start_trig("/Dev1/ao/StartTrigger")
    writer, reader = AnalogMultiChannelWriter(ao.out_stream), AnalogMultiChannelReader(ai.in_stream)
    writer.verify_array_shape = reader.verify_array_shape = False
    return channel, ao, ai, writer, reader


def emulator_alone(rate_hz: float, block_size: int, axes: int = 1, seconds: float = 3.0,
                   emulator_args: tuple = ()) -> dict:
    """The pair's limit: a trivial client writes one block and reads one block, as fast as it goes (module notes).

    The emulator runs its plant behind the AO channels on a data-paced clock (configured at ``rate_hz``,
    so the models are the driver trial's). Returns ``samples_per_s`` (per channel), ``write_us`` and
    ``read_us`` (median per call), ``client_cpu_pct``, ``emulator_cpu_pct`` (of one core), ``load``.
    """
    with EmulatorProcess("--clock", "paced", *emulator_args) as emu:
        channel, ao, ai, writer, reader = _trivial_tasks(emu.address, rate_hz, block_size, axes)
        try:
            block = np.ascontiguousarray(np.tile(2.0 * np.sin(np.arange(block_size) / 50.0), (axes, 1)))
            buf = np.zeros((axes, block_size))
            writer.write_many_sample(block)
            ai.start()
            ao.start()
            for _ in range(3):  # warm up: first calls, first model steps
                writer.write_many_sample(block)
                reader.read_many_sample(buf, number_of_samples_per_channel=block_size)
            writes, reads = [], []
            cpu0, emu0, t0 = _cpu_s(), emu.cpu_seconds(), time.perf_counter()
            while time.perf_counter() - t0 < seconds or len(writes) < 3:
                a = time.perf_counter()
                writer.write_many_sample(block)
                b = time.perf_counter()
                reader.read_many_sample(buf, number_of_samples_per_channel=block_size)
                writes.append(b - a)
                reads.append(time.perf_counter() - b)
            wall = time.perf_counter() - t0
            cpu, emu_cpu = _cpu_s() - cpu0, emu.cpu_seconds() - emu0
        finally:
            for task in (ao, ai):
                task.close()
            channel.close()
    return {"rate_hz": float(rate_hz), "block_size": int(block_size), "axes": int(axes),
            "samples_per_s": round(len(writes) * block_size / wall), "blocks": len(writes),
            "write_us": round(1e6 * float(np.median(writes))), "read_us": round(1e6 * float(np.median(reads))),
            "client_cpu_pct": round(100 * cpu / wall, 1), "emulator_cpu_pct": round(100 * emu_cpu / wall, 1),
            "load": _load()}


def _feed(core: DriverCore, rate_hz: float, block_size: int, n_blocks: int, lead_s: float, fed: list,
          stop: threading.Event) -> None:
    """The producer: ``n_blocks`` blocks of a 75 Hz sine on every axis, each ``lead_s`` before its time."""
    t0 = time.monotonic()
    n = np.arange(block_size)
    while fed[0] < n_blocks and not stop.is_set():
        due = t0 + fed[0] * block_size / rate_hz - lead_s
        wait = due - time.monotonic()
        if wait > 0:
            time.sleep(min(wait, 0.05))
            continue
        first = fed[0] * block_size
        x = 2.0 * np.sin(2 * np.pi * 75.0 * (first + n) / rate_hz)
        for axis in range(core.s.n_axes):
            core.accept(axis, first, x, rate_hz)
        fed[0] += 1


def stream_trial(rate_hz: float, duration_s: float, block_size: int = 1024, prefill_blocks: int = 4,
                 lead_s: float | None = None, emulator_args: tuple = (), axes: int = 1) -> dict:
    """Stream ``duration_s`` at ``rate_hz`` through the driver's I/O path into a fresh emulator; counts and costs.

    ``lead_s`` (how far the producer runs ahead of the wall clock) defaults to what the driver's FIFO
    holds plus two blocks, and at least 0.25 s, as a real-time generator's lead must exceed it.
    Returns a dict: ``ok``, ``rate_hz``, ``card_rate_hz`` (as coerced by the card), ``blocks_fed``,
    ``blocks_written``, ``blocks_measured``, ``held_blocks``, ``faults``, ``driver_cpu_pct``,
    ``emulator_cpu_pct`` (of one core), ``writes_per_block`` and ``reads_per_block`` (gRPC calls over the
    blocks written, the prefill's, ramp's and stop's included), ``load`` and ``wall_s``.
    """
    if lead_s is None:
        lead_s = max(0.25, (prefill_blocks + 2) * block_size / rate_hz)
    values = defaults("daq_driver")
    values.update(sample_rate_hz=float(rate_hz), block_size=int(block_size), prefill_blocks=int(prefill_blocks))
    if axes > 1:
        values.update(axes=[f"/bench_{k}" for k in range(axes)], ao_channel=f"ao0:{axes - 1}",
                      ai_channel=f"ai0:{axes - 1}")
    with EmulatorProcess(*emulator_args) as emu:
        values["grpc_address"] = emu.address
        settings = driver_settings(values)
        device = DaqmxDevice(settings, task_prefix="bench")
        device.open()
        events: list = []
        measured = [0]
        details: list = []

        def report(kind, detail, level, count):
            events.append((kind, level, count))
            details.append((kind, detail, level))

        core = DriverCore(settings, lambda a, f, x: measured.__setitem__(0, measured[0] + 1), report)
        n_blocks = int(np.ceil(duration_s * rate_hz / block_size))
        fed = [0]
        stop = threading.Event()

        gc.freeze()  # as run_node does for the driver node: no full collection walks numpy/scipy mid-stream
        cpu0, emu0, busy0, t_start = _cpu_s(), emu.cpu_seconds(), _machine_busy_s(), time.monotonic()
        core.start(device)
        producer = threading.Thread(target=_feed, args=(core, rate_hz, block_size, n_blocks, lead_s, fed, stop),
                                    daemon=True)
        producer.start()
        while producer.is_alive() and core.running:
            producer.join(0.2)
        # Let the last blocks through the FIFO, then stop (a ramp). Holds after the feed ended do not count.
        deadline = time.monotonic() + 2.0 + 4 * prefill_blocks * block_size / rate_hz
        while measured[0] < n_blocks and core.running and time.monotonic() < deadline:
            time.sleep(0.01)
        snap_before_stop = core.snapshot()
        holds = [h for h in core.engine.hold_log if h[0] < n_blocks * block_size]
        stop.set()
        core.stop()
        wall = time.monotonic() - t_start
        cpu, emu_cpu, busy = _cpu_s() - cpu0, emu.cpu_seconds() - emu0, _machine_busy_s() - busy0
        calls = dict(device.policy.counts)
        device.close()
    faults = [k for k, level, _ in events if level >= 2 and k in ("ao_underflow", "ai_overflow", "clock_stalled",
                                                                  "device_error", "connection_lost")]
    result = {"rate_hz": float(rate_hz), "card_rate_hz": float(device.rate_hz), "duration_s": float(duration_s),
              "block_size": int(block_size), "axes": int(axes), "blocks_fed": fed[0],
              "blocks_written": int(snap_before_stop.get("blocks_written", 0)),
              "blocks_measured": int(measured[0]), "held_blocks": len(holds),
              "held_samples": int(sum(h[2] for h in holds)), "faults": faults,
              "driver_cpu_pct": round(100 * cpu / wall, 1), "emulator_cpu_pct": round(100 * emu_cpu / wall, 1),
              "others_cpu_pct": round(100 * (busy - cpu - emu_cpu) / wall, 1), "wall_s": round(wall, 2),
              "fault_detail": next((d for k, d, level in details if level >= 2), ""), "load": _load()}
    written = max(1, int(core.snapshot().get("blocks_written", 0)))
    result["writes_per_block"] = round(calls.get("WriteAnalogF64", 0) / written, 3)
    result["reads_per_block"] = round(calls.get("ReadAnalogF64", 0) / written, 3)
    result["ok"] = trial_passed(result, n_blocks)
    return result


def trial_passed(result: dict, n_blocks: int) -> bool:
    """A trial passes with no fault, all ``n_blocks`` fed and measured, and none held before the feed ended.

    Held after the feed ended (the run is over, the card keeps running) is expected and not counted in
    ``held_blocks``; before, it is a miss.
    """
    return (not result["faults"] and result["blocks_fed"] == n_blocks and result["blocks_measured"] >= n_blocks
            and result["held_blocks"] == 0)


def _search(trial, start_hz: float, max_hz: float, tolerance: float) -> tuple[float | None, float | None]:
    """Doubling from ``start_hz`` (capped at ``max_hz``) until ``trial(rate)`` fails, then bisection: (lo, hi)."""
    lo, hi, rate = None, None, float(min(start_hz, max_hz))
    while True:
        if trial(rate)["ok"]:
            lo = rate
            if rate >= max_hz:
                break
            rate = min(rate * 2, max_hz)
        else:
            hi = rate
            break
    if lo is None:  # even the start failed: look below it
        rate = hi / 2
        while rate >= start_hz / 8:
            if trial(rate)["ok"]:
                lo = rate
                break
            hi, rate = rate, rate / 2
    if lo is not None and hi is not None:
        while hi / lo > 1 + tolerance:
            mid = round(np.sqrt(lo * hi) / 1000) * 1000
            if mid <= lo or mid >= hi:
                break
            if trial(mid)["ok"]:
                lo = mid
            else:
                hi = mid
    return lo, hi


def confirmation_ladder(best: float | None, start_hz: float) -> list[float]:
    """The rates a confirmation tries, highest first: the best short trial's, halfway (geometric) down, the start.

    Three at most, so that a loaded machine, on which a long trial fails more often than a short one,
    bounds the benchmark's time and still confirms the start rate (the target) when the driver holds it.
    """
    if best is None:
        return []
    if best <= start_hz:
        return [best]
    mid = round(np.sqrt(best * start_hz) / 1000) * 1000
    return [best] + [r for r in (mid, start_hz) if start_hz <= r < best]


def sustained_rate(start_hz: float = 500_000.0, block_size: int | None = None, trial_s: float = 10.0,
                   confirm_s: float = 60.0, tolerance: float = 0.1, max_hz: float | None = None,
                   confirm_hz: float | None = 63_000.0, confirm_block: int = 1024, emulator_args: tuple = (),
                   quick: bool = False, retry_if_others_pct: float = 30.0, prefill_blocks: int = 4, axes: int = 1,
                   alone_s: float = 3.0) -> dict:
    """The highest rate per axis the driver and the emulator sustain, confirmed for ``confirm_s``, and the pair's limit.

    ``block_size`` None: :func:`block_for_rate` at every rate. ``max_hz`` None: :func:`card_max_rate_hz`.
    Every driver trial is preceded by an :func:`emulator_alone` run of ``alone_s`` at the same rate, block
    size and axes (in the trial's ``emulator_alone``). Returns a dict: ``highest_sustained_hz``
    (confirmed; None if not), ``emulator_alone_sps`` (the run before the confirmation), ``ratio`` (the
    first over the second), ``emulator_alone_median_sps`` and ``ratio_to_median`` (the median of the
    ``emulator_alone_runs`` runs at the confirmation's block size), ``trials`` (every
    :func:`stream_trial` result), ``confirmation`` and ``at_confirm_hz`` (the ``confirm_s`` runs at the
    best rate and at ``confirm_hz`` in ``confirm_block``
    blocks). A failed confirmation goes down :func:`confirmation_ladder`. ``quick`` skips the
    confirmations (``highest_sustained_hz`` is then the short trials'). A trial that fails while the rest
    of the machine used more than ``retry_if_others_pct`` % of a core is repeated (twice at most); if it
    still fails so, it counts as a failure and is marked ``inconclusive`` (the machine, not the driver,
    was the limit).
    """
    trials = []
    max_hz = card_max_rate_hz(axes) if max_hz is None else float(max_hz)

    def trial(rate: float, seconds: float = trial_s, block: int | None = block_size) -> dict:
        # A failure while other processes kept a core busy says more about them than about us: try again
        # (at most twice), and keep every attempt in the record.
        block = block or block_for_rate(rate)
        for _ in range(3):
            alone = emulator_alone(rate, block, axes, alone_s, emulator_args) if alone_s > 0 else None
            res = stream_trial(rate, seconds, block, prefill_blocks, emulator_args=emulator_args, axes=axes)
            res["emulator_alone"] = alone
            res["inconclusive"] = not res["ok"] and res["others_cpu_pct"] >= retry_if_others_pct
            trials.append(res)
            if not res["inconclusive"]:
                break
        return res

    lo, hi = _search(trial, start_hz, max_hz, tolerance)
    out = {"axes": axes, "block_size": block_size, "trial_s": trial_s, "confirm_s": confirm_s, "first_failing_hz": hi,
           "max_hz": max_hz, "trials": trials, "confirmation": None, "at_confirm_hz": None}
    best = lo if quick else None  # quick: the short trials' best, unconfirmed
    for rate in ([] if quick else confirmation_ladder(lo, start_hz)):
        # The short trials bracket; a long one is the claim. Down the ladder until one holds.
        out["confirmation"] = trial(rate, confirm_s)
        best = rate if out["confirmation"]["ok"] else None
        if best is not None:
            break
    out["highest_sustained_hz"] = best
    out["highest_in_short_trials_hz"] = lo
    out["prefill_blocks"] = prefill_blocks
    claim = out["confirmation"] or next((t for t in reversed(trials) if t["ok"] and t["rate_hz"] == lo), None)
    alone = (claim or {}).get("emulator_alone") or {}
    out["block_size_at_best"] = claim["block_size"] if claim else None
    out["emulator_alone_sps"] = alone.get("samples_per_s")
    out["ratio"] = round(best / alone["samples_per_s"], 3) if best and alone.get("samples_per_s") else None
    # The emulator alone is as noisy as the machine: its median over every run at the claim's block size too.
    same = [t["emulator_alone"]["samples_per_s"] for t in trials
            if t.get("emulator_alone") and claim and t["block_size"] == claim["block_size"]]
    out["emulator_alone_median_sps"] = round(float(np.median(same))) if same else None
    out["emulator_alone_runs"] = len(same)
    out["ratio_to_median"] = round(best / out["emulator_alone_median_sps"], 3) if best and same else None
    out["load"] = claim.get("load") if claim else None
    if not quick and confirm_hz:
        out["at_confirm_hz"] = trial(confirm_hz, confirm_s, confirm_block)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m piezo_daq.bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--block", type=int, default=0, help="samples per block (0: by the rate, block_for_rate)")
    ap.add_argument("--axes", type=int, default=1)
    ap.add_argument("--start", type=float, default=500_000.0)
    ap.add_argument("--trial-s", type=float, default=10.0)
    ap.add_argument("--confirm-s", type=float, default=60.0)
    ap.add_argument("--quick", action="store_true", help="no confirmation trials")
    ap.add_argument("--prefill-blocks", type=int, default=4, help="the driver's FIFO depth in blocks")
    ap.add_argument("--single", type=float, default=None, help="one trial at this rate for --confirm-s, and stop")
    ap.add_argument("--alone", action="store_true", help="with --single: the emulator-alone run only")
    args = ap.parse_args(argv)
    block = args.block or None
    if args.single:
        b = block or block_for_rate(args.single)
        if args.alone:
            print(json.dumps(emulator_alone(args.single, b, args.axes, args.confirm_s)))
        else:
            print(json.dumps(stream_trial(args.single, args.confirm_s, b, args.prefill_blocks, axes=args.axes)))
        return 0
    print(json.dumps(sustained_rate(args.start, block, args.trial_s, args.confirm_s, quick=args.quick,
                                    prefill_blocks=args.prefill_blocks, axes=args.axes)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
