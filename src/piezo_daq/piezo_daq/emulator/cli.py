"""``daq_emulator``: an NI-DAQmx device emulator serving NI's gRPC Device Server protocol, on loopback.

Usage::

    daq_emulator --port 0 [--params-file F ...] [--namespace /piezo | --axes /piezo_x,/piezo_y]
                 [--drive-mode voltage] [-p tube_sim.seed:=3 ...] [--clock wall|paced] [--time-scale X]
                 [--device Dev1] [--sensor-gain-um-per-v 1.0] [--sensor-offset-um 0.0] [--backend plant|loopback]
                 [--pfi-period PFI0=0.5 ...]
                 [--height-channel ai2 [--height-gain-um-per-v 1.0] [--height-offset-um 0.0]
                  [--height-namespace /piezo_z] [-p probe_sim.sample:=steps ...]]

Prints ``PORT <n>`` on stdout once it listens (``--port 0`` picks a free port), then serves until
SIGINT or SIGTERM. Point the driver at it with ``grpc_address: 127.0.0.1:<n>``.

The card (``--device``, a PCIe-6361: 2 AO at +-10 V, 16 AI, 16 bit) has our amplifier, tube and sensor
behind each AO channel (``--backend plant``), parameterised by the ``amplifier`` and ``tube_sim``
sections of the parameter files, resolved for ``--namespace`` as those nodes would resolve them (``-p``
values last); with ``--axes`` each AO channel k takes the sections of the k-th namespace. Without
``--axes``, channel k's sensor seed is the resolved seed + k.

``--clock wall`` (default): the sample clock runs on wall time, ``--time-scale`` times faster;
writes that come late underflow as on a card. ``--clock paced``: the clock runs on the data (every
written sample is generated at once, never an underflow), for deterministic batch runs whatever the
host's speed; pair it with the driver's ``realtime: false``.

``--pfi-period PFI0=0.5``: a square wave of that period (s) on a PFI line, whose edges fire the start
triggers armed on it; otherwise only the control service's ``fire_pfi`` makes an edge there.

``--height-channel ai2``: that AI channel reads the height of a sample under the tip (an AFM's z
signal), from the true positions of AO 0's tube (x) and AO 1's (y) at each tick, as ``probe_sim``
reads it: the sample, z loop, z noise and seed are the ``probe_sim`` section of the parameter files
resolved for ``--height-namespace`` (default ``/piezo_z``, where probe_sim runs), ``-p probe_sim.*``
last; volts = (height - offset) / gain. Plant backend only.
"""

from __future__ import annotations

import argparse
import gc
import logging
import re
import signal
import sys
import threading
from collections.abc import Sequence

from piezo_daq.emulator.clock import CLOCKS
from piezo_daq.emulator.plant import HeightWiring, PlantBackend, channel_parameters, probe_parameters
from piezo_daq.emulator.server import DaqmxEmulator
from piezo_daq.emulator.spec import LoopbackBackend, pcie_6361
from piezo_model import parameters

__all__ = ["ai_index", "build_emulator", "main", "parse_overrides"]


def parse_overrides(items: Sequence[str]) -> dict:
    """``-p`` items of the emulated ``amplifier``, ``tube_sim`` and ``probe_sim`` to ``{node: {param: value}}``."""
    return parameters.parse_overrides(items, nodes=("amplifier", "tube_sim", "probe_sim"))


def ai_index(channel: str, device: str) -> int:
    """The index of an AI channel named 'ai2' or 'Dev1/ai2' (ValueError otherwise)."""
    m = re.match(rf"^(?:/?{re.escape(device)}/)?ai(\d+)$", channel.strip(), re.IGNORECASE)
    if m is None:
        raise ValueError(f"--height-channel {channel!r}: expected an AI channel of {device}, e.g. 'ai2' or "
                         f"'{device}/ai2'")
    return int(m.group(1))


def build_emulator(params_files: Sequence[str] = (), namespace: str = "/piezo", axes: Sequence[str] = (),
                   drive_mode: str | None = None, overrides: dict | None = None, device: str = "Dev1",
                   backend: str = "plant", sensor_gain_um_per_v: float = 1.0, sensor_offset_um: float = 0.0,
                   clock: str = "wall", time_scale: float = 1.0, port: int = 0, unlimited_rates: bool = False,
                   log_rpcs: bool = False, n_ao: int = 2, n_ai: int = 16, exact_rates: bool = False,
                   pfi_periods: dict[str, float] | None = None, height_channel: str = "",
                   height_gain_um_per_v: float = 1.0, height_offset_um: float = 0.0,
                   height_namespace: str = "/piezo_z") -> DaqmxEmulator:
    """The emulator the CLI serves (not started): one card with its backend, from parameter files.

    Raises ValueError (bad parameters) like the CLI, which exits with status 2 on it.
    """
    extra = dict(ao_max_rate=1e9, ai_max_single_chan_rate=1e9, ai_max_multi_chan_rate=1e9) if unlimited_rates else {}
    if exact_rates:
        extra["timebase_hz"] = 0.0
    spec = pcie_6361(device, n_ao=n_ao, n_ai=n_ai, **extra)
    overrides = {k: dict(v) for k, v in (overrides or {}).items()}
    if drive_mode:
        overrides.setdefault("amplifier", {})["drive_mode"] = drive_mode
    if height_channel and backend != "plant":
        raise ValueError("--height-channel needs the plant backend (the height is read at the tubes' positions)")
    if backend == "loopback":
        be = LoopbackBackend(spec.n_ao, spec.n_ai)
    elif backend == "plant":
        spaces = list(axes) or [namespace] * spec.n_ao
        if len(spaces) > spec.n_ao:
            raise ValueError(f"{len(spaces)} axes but {spec.name} has {spec.n_ao} AO channels")
        channels = [channel_parameters(params_files, ns, overrides, seed_offset=0 if axes else k)
                    for k, ns in enumerate(spaces)]
        height = None
        if height_channel:
            height = HeightWiring(ai_index(height_channel, device),
                                  probe_parameters(params_files, height_namespace, overrides.get("probe_sim")),
                                  gain_um_per_v=height_gain_um_per_v, offset_um=height_offset_um)
        be = PlantBackend(spec.n_ao, spec.n_ai, channels, sensor_gain_um_per_v, sensor_offset_um, height=height)
    else:
        raise ValueError(f"backend must be 'plant' or 'loopback', got {backend!r}")
    periods = {f"{device}/{line}": s for line, s in (pfi_periods or {}).items()}
    return DaqmxEmulator([spec], backends={spec.name: be}, clock=clock, time_scale=time_scale, port=port,
                         log_rpcs=log_rpcs, pfi_periods=periods)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="daq_emulator", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--port", type=int, default=0, help="TCP port on 127.0.0.1 (0: a free one)")
    parser.add_argument("--params-file", action="append", default=[], metavar="FILE",
                        help="ROS 2 parameters file with amplifier / tube_sim sections (repeatable, in order)")
    parser.add_argument("--namespace", default="/piezo", help="namespace whose sections apply (default /piezo)")
    parser.add_argument("--axes", default="", help="comma-separated namespaces, one per AO channel")
    parser.add_argument("--drive-mode", default=None, help="the amplifier's drive_mode (voltage, charge, ...)")
    parser.add_argument("-p", "--param", action="append", default=[], metavar="NODE.PARAM:=VALUE",
                        help="override an amplifier, tube_sim or probe_sim parameter")
    parser.add_argument("--device", default="Dev1", help="device name (default Dev1)")
    parser.add_argument("--backend", choices=("plant", "loopback"), default="plant",
                        help="behind the AO channels: amplifier + tube + sensor (plant) or a wire to AI (loopback)")
    parser.add_argument("--sensor-gain-um-per-v", type=float, default=1.0)
    parser.add_argument("--sensor-offset-um", type=float, default=0.0)
    parser.add_argument("--clock", choices=CLOCKS, default="wall", help="wall-time sample clock or data-paced")
    parser.add_argument("--time-scale", type=float, default=1.0, help="device seconds per wall second (wall clock)")
    parser.add_argument("--unlimited-rates", action="store_true", help="lift the card's rate limits")
    parser.add_argument("--exact-rates", action="store_true",
                        help="run any requested rate exactly (a real card coerces it to its 100 MHz timebase)")
    parser.add_argument("--pfi-period", action="append", default=[], metavar="PFI<n>=SECONDS",
                        help="a square wave on a PFI line: its edges fire the start triggers armed on it")
    parser.add_argument("--height-channel", default="", metavar="aiN",
                        help="AI channel that reads the sample's height at the tubes' true x (AO 0), y (AO 1)")
    parser.add_argument("--height-gain-um-per-v", type=float, default=1.0)
    parser.add_argument("--height-offset-um", type=float, default=0.0)
    parser.add_argument("--height-namespace", default="/piezo_z",
                        help="namespace whose probe_sim sections give the sample (default /piezo_z)")
    parser.add_argument("--log-rpcs", action="store_true", help="log every call at DEBUG level on stderr")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.log_rpcs else logging.WARNING, stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        periods = {}
        for item in args.pfi_period:
            line, sep, seconds = item.partition("=")
            if not sep:
                raise ValueError(f"--pfi-period wants PFI<n>=SECONDS, got {item!r}")
            periods[line.strip()] = float(seconds)
        emu = build_emulator(args.params_file, args.namespace, [a for a in args.axes.split(",") if a],
                             args.drive_mode, parse_overrides(args.param), args.device, args.backend,
                             args.sensor_gain_um_per_v, args.sensor_offset_um, args.clock, args.time_scale, args.port,
                             args.unlimited_rates, args.log_rpcs, exact_rates=args.exact_rates,
                             pfi_periods=periods, height_channel=args.height_channel,
                             height_gain_um_per_v=args.height_gain_um_per_v, height_offset_um=args.height_offset_um,
                             height_namespace=args.height_namespace)
        port = emu.start()
    except (ValueError, OSError, KeyError, RuntimeError) as exc:
        print(f"daq_emulator: {exc}", file=sys.stderr, flush=True)
        return 2
    # What is built now lives until exit: frozen, the collector's full passes no longer walk it (tens of
    # milliseconds each with numpy/scipy loaded, enough to underflow a FIFO of a few blocks).
    gc.freeze()
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print(f"PORT {port}", flush=True)
    while not stop.wait(0.5):
        pass
    emu.stop(grace=0.5)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
