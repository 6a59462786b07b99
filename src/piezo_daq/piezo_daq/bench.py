"""Driver + emulator throughput: the highest sample rate streamed with zero underflows (pure Python, no ROS).

:func:`sustained_rate` runs the driver's own I/O path, :class:`~piezo_daq.driver_core.DriverCore` on a
:class:`~piezo_daq.daqmx_io.DaqmxDevice` (the real ``nidaqmx`` client over gRPC), against ``daq_emulator``
in its own process with the amplifier and tube behind the AO channel and its sample clock on wall time.
A producer thread feeds ``amplifier_input`` blocks on the wall clock, ``lead_s`` ahead, as the real-time
generator does. A trial passes when, over its whole length, the card did not underflow (no fault) and
no block was held (every block was there when its turn came), and every written block was measured.

The search doubles the rate from ``start_hz`` until a trial fails, bisects to ``tolerance``, then
confirms the best rate (and ``confirm_hz``, 63 kS/s by default) with ``confirm_s`` trials. What is left
out here is ROS: the driver node's subscription and publication cost (the graph benchmark has it).

``python -m piezo_daq.bench [--quick]`` prints the result as JSON; ``make bench`` can call the function.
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
from piezo_daq.parameters import driver_settings

__all__ = ["stream_trial", "sustained_rate", "trial_passed"]


def _cpu_s() -> float:
    t = os.times()
    return t.user + t.system


def _machine_busy_s() -> float:
    """CPU seconds the whole machine (all cores, all processes) has been busy since boot."""
    with open("/proc/stat") as f:
        fields = [int(x) for x in f.readline().split()[1:]]
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)
    return (sum(fields[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def stream_trial(rate_hz: float, duration_s: float, block_size: int = 1024, prefill_blocks: int = 4,
                 lead_s: float = 0.25, emulator_args: tuple = (), axes: int = 1) -> dict:
    """Stream ``duration_s`` at ``rate_hz`` through the driver's I/O path into a fresh emulator; counts and costs.

    Returns a dict: ``ok``, ``rate_hz``, ``card_rate_hz`` (as coerced by the card), ``blocks_fed``,
    ``blocks_written``, ``blocks_measured``, ``held_blocks``, ``faults``, ``driver_cpu_pct``,
    ``emulator_cpu_pct`` (of one core) and ``wall_s``.
    """
    values = defaults("daq_driver")
    values.update(sample_rate_hz=float(rate_hz), block_size=int(block_size), prefill_blocks=int(prefill_blocks))
    if axes > 1:
        values.update(axes=[f"/bench_{k}" for k in range(axes)], ao_channel=f"ao0:{axes - 1}",
                      ai_channel=f"ai0:{axes - 1}")
    with EmulatorProcess("--unlimited-rates", *emulator_args) as emu:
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

        def produce():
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
                for axis in range(settings.n_axes):
                    core.accept(axis, first, x, rate_hz)
                fed[0] += 1

        gc.freeze()  # as run_node does for the driver node: no full collection walks numpy/scipy mid-stream
        cpu0, emu0, busy0, t_start = _cpu_s(), emu.cpu_seconds(), _machine_busy_s(), time.monotonic()
        core.start(device)
        producer = threading.Thread(target=produce, daemon=True)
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
              "fault_detail": next((d for k, d, level in details if level >= 2), "")}
    result["ok"] = trial_passed(result, n_blocks)
    return result


def trial_passed(result: dict, n_blocks: int) -> bool:
    """A trial passes with no fault, all ``n_blocks`` fed and measured, and none held before the feed ended.

    Held after the feed ended (the run is over, the card keeps running) is expected and not counted in
    ``held_blocks``; before, it is a miss.
    """
    return (not result["faults"] and result["blocks_fed"] == n_blocks and result["blocks_measured"] >= n_blocks
            and result["held_blocks"] == 0)


def sustained_rate(start_hz: float = 63_000.0, block_size: int = 1024, trial_s: float = 10.0, confirm_s: float = 60.0,
                   tolerance: float = 0.1, max_hz: float = 4.0e6, confirm_hz: float | None = 63_000.0,
                   emulator_args: tuple = (), quick: bool = False, retry_if_others_pct: float = 30.0,
                   prefill_blocks: int = 4) -> dict:
    """The highest rate the driver and the emulator sustain (doubling, then bisection), confirmed for ``confirm_s``.

    Returns a dict: ``highest_sustained_hz`` (confirmed; None if even ``start_hz`` failed), ``trials`` (every
    trial's :func:`stream_trial` result), ``confirmation`` and ``at_confirm_hz`` (the ``confirm_s`` runs at the
    best rate and at ``confirm_hz``). ``quick`` skips the confirmations. A trial that fails while the rest of
    the machine used more than ``retry_if_others_pct`` % of a core is repeated (twice at most); if it still
    fails so, it counts as a failure for the search, is marked ``inconclusive``, and the confirmation does not
    step down on it (the machine, not the driver, was the limit).
    """
    trials = []

    def trial(rate: float, seconds: float) -> dict:
        # A failure while other processes kept a core busy says more about them than about us: try again
        # (at most twice), and keep every attempt in the record.
        for _ in range(3):
            res = stream_trial(rate, seconds, block_size, prefill_blocks, emulator_args=emulator_args)
            res["inconclusive"] = not res["ok"] and res["others_cpu_pct"] >= retry_if_others_pct
            trials.append(res)
            if not res["inconclusive"]:
                break
        return res

    lo, hi, rate = None, None, float(start_hz)
    while rate <= max_hz:
        if trial(rate, trial_s)["ok"]:
            lo, rate = rate, rate * 2
        else:
            hi = rate
            break
    if lo is not None and hi is not None:
        while hi / lo > 1 + tolerance:
            mid = round(np.sqrt(lo * hi) / 1000) * 1000
            if mid <= lo or mid >= hi:
                break
            if trial(mid, trial_s)["ok"]:
                lo = mid
            else:
                hi = mid
    out = {"block_size": block_size, "trial_s": trial_s, "confirm_s": confirm_s, "first_failing_hz": hi,
           "trials": trials, "confirmation": None, "at_confirm_hz": None}
    best = lo
    if not quick and best is not None:
        # Step down until a long trial holds (the short ones bracket; the long one is the claim).
        while best is not None:
            res = trial(best, confirm_s)
            out["confirmation"] = res
            if res["ok"] or res["inconclusive"]:
                break
            best = best * 0.9 if best * 0.9 >= start_hz * 0.5 else None
    if out["confirmation"] is not None and not out["confirmation"]["ok"]:
        best = None  # not confirmed (inconclusive: see the trials' others_cpu_pct)
    out["highest_sustained_hz"] = best
    out["highest_in_short_trials_hz"] = lo
    out["prefill_blocks"] = prefill_blocks
    if not quick and confirm_hz:
        out["at_confirm_hz"] = trial(confirm_hz, confirm_s)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m piezo_daq.bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--block", type=int, default=1024)
    ap.add_argument("--start", type=float, default=63_000.0)
    ap.add_argument("--trial-s", type=float, default=10.0)
    ap.add_argument("--confirm-s", type=float, default=60.0)
    ap.add_argument("--quick", action="store_true", help="no confirmation trials")
    ap.add_argument("--prefill-blocks", type=int, default=4, help="the driver's FIFO depth in blocks")
    ap.add_argument("--single", type=float, default=None, help="one trial at this rate for --confirm-s, and stop")
    args = ap.parse_args(argv)
    if args.single:
        print(json.dumps(stream_trial(args.single, args.confirm_s, args.block, args.prefill_blocks)))
        return 0
    print(json.dumps(sustained_rate(args.start, args.block, args.trial_s, args.confirm_s, quick=args.quick,
                                    prefill_blocks=args.prefill_blocks)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
