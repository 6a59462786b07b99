"""The hardware side of an experiment's graph: nothing to start (sim, external), or the DAQ emulator (daq).

With ``--hardware daq`` the graph runs ``piezo_daq``'s ``daq_driver`` in place of ``amplifier`` +
``tube_sim``. Its card is, unless the parameter files give the driver a ``grpc_address`` (a running
``daq_emulator`` or an NI gRPC Device Server), a ``daq_emulator`` that this module starts for the run
and stops after it: the same ``amplifier`` and ``tube_sim`` sections of the parameter files (and the
run's overrides of them) configure the emulated amplifier and tube, so the numbers match ``--hardware
sim`` with the same seeds. One quantity has one source: the emulated sensor takes the driver's
``sensor_gain_um_per_v`` and ``sensor_offset_um`` (so the driver's scaling gives the true position
back), and the driver's amplifier values (its published ``drive_limits``) must equal the ``amplifier``
section the emulator simulates: a run where they differ is refused, naming both values.

Several axes (the driver's ``axes``, e.g. ``config/raster_two_axes.yaml``'s ``/piezo_x``,
``/piezo_y``): the emulator gets one tube per axis (``--axes``, each the sections of its namespace;
``axis_overrides`` gives each axis' own amplifier and tube_sim values, written to a parameter file
for it). The driver's ``height_channel`` wires the emulator's height channel the same way as the
sensor: its channel, ``height_gain_um_per_v`` and ``height_offset_um`` and the namespace of its
``height_topic`` (where ``probe_sim`` would run, whose sections give the sample) come from the
driver's parameters; the run's ``probe_sim`` overrides go to the emulator as ``-p probe_sim.*``.

Experiments are batch runs: the emulator's clock is paced by the data (``--clock paced``, never an
underflow whatever the host's load) and the driver waits for every block (``realtime: false``). A
card given by address runs on its own clock: the driver stays real time.

The rate: ``piezo-experiment --hardware daq`` gives the shipped ``daq.yaml`` first (62500 S/s, a rate
the card makes exactly). The card (the emulator, or the one at the address) is asked which rate it
makes before the graph starts (:func:`piezo_bringup.card_clock.follow_card_rate`): one it does not
make is refused with the driver's reason, unless the driver's ``card_rate`` is ``follow``: then every
node gets the rate the card makes.
"""

from __future__ import annotations

import contextlib
import json
import posixpath
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

from piezo_bringup.card_clock import follow_card_rate
from piezo_bringup.hosts import command_prefix
from piezo_bringup.launcher import GraphError
from piezo_daq.emulator.process import EmulatorProcess
from piezo_daq.parameters import amplifier_mismatches

from piezo_experiments.common import node_params

__all__ = ["hardware_side"]


@contextlib.contextmanager
def hardware_side(hardware: str, drive_mode: str, params_files, overrides: dict, namespace: str = "/piezo",
                  log_dir=None, axis_overrides: dict | None = None) -> Iterator[dict]:
    """Start what the graph's hardware side needs for one run; yield the overrides it adds.

    Parameters
    ----------
    hardware : {'sim', 'external', 'daq'}
        Who stands where the hardware is (:data:`piezo_bringup.graph.HARDWARE`).
    drive_mode : str
        The amplifier's mode (node parameter value).
    params_files : list of path
        The run's parameter files after the shipped ``params.yaml``, in order.
    overrides : dict
        The run's ``{node: {param: value}}``; its ``amplifier``, ``tube_sim`` (unless ``axis_overrides``
        gives them) and ``probe_sim`` entries go to the emulator.
    namespace : str
        The driver's namespace (its sections of the files apply).
    log_dir : path, optional
        Where ``daq_emulator.log`` (and the per-axis parameter file) go.
    axis_overrides : dict, optional
        ``{axis namespace: {node: {param: value}}}``: each axis' ``amplifier`` and ``tube_sim`` values
        (e.g. its own sensor seed), in place of ``overrides``' ones.

    Yields
    ------
    dict
        ``{node: {param: value}}`` to merge into the graph's overrides (empty unless ``daq``); with
        ``card_rate: follow`` it gives every node the card's ``sample_rate_hz``.

    """
    if hardware != "daq":
        yield {}
        return
    files = [Path(p) for p in params_files]
    driver = node_params("daq_driver", files, overrides.get("daq_driver"), namespace)
    if driver["grpc_address"].strip():
        yield _at_card_rate(driver, {})
        return
    axes = [a.rstrip("/") for a in driver["axes"] or []]
    per_axis = axis_overrides or {}
    for ns in axes or [namespace]:
        own = per_axis.get(ns, overrides)
        amplifier = node_params("amplifier", files, own.get("amplifier"), ns)
        mismatches = amplifier_mismatches(dict(driver, drive_mode=drive_mode),
                                          dict(amplifier, drive_mode=drive_mode))
        if mismatches:
            raise GraphError("--hardware daq: the driver would publish drive limits of another amplifier than the "
                             f"emulated one{f' of {ns}' if axes else ''} ({'; '.join(mismatches)}): give both "
                             "sections the same values")
    args = (["--axes", ",".join(axes)] if axes else ["--namespace", namespace]) + [
        "--drive-mode", drive_mode, "--clock", "paced",
        "--sensor-gain-um-per-v", repr(float(driver["sensor_gain_um_per_v"])),
        "--sensor-offset-um", repr(float(driver["sensor_offset_um"]))]
    height = driver["height_channel"].strip()
    if height:
        # The emulated z signal is scaled as the driver reads it: the height it publishes is the sample's.
        args += ["--height-channel", height.rsplit("/", 1)[-1],
                 "--height-gain-um-per-v", repr(float(driver["height_gain_um_per_v"])),
                 "--height-offset-um", repr(float(driver["height_offset_um"])),
                 "--height-namespace", posixpath.dirname(driver["height_topic"].strip()) or namespace]
    log_path = None
    if log_dir is not None:
        Path(log_dir).mkdir(parents=True, exist_ok=True)
        log_path = Path(log_dir) / "daq_emulator.log"
    if per_axis:
        files = files + [_axis_params_file(per_axis, log_dir)]
    for f in files:
        args += ["--params-file", str(f)]
    for node in ("probe_sim",) + (() if per_axis else ("amplifier", "tube_sim")):
        for name, value in (overrides.get(node) or {}).items():
            args += ["-p", f"{node}.{name}:={json.dumps(value)}"]  # JSON is YAML
    # On a two-host rig it runs on host B, beside the driver (it listens on loopback there).
    with EmulatorProcess(*args, log_path=log_path, command_prefix=command_prefix("daq_emulator")) as emu:
        yield _at_card_rate(driver, {"daq_driver": {"grpc_address": emu.address, "realtime": False}})


def _axis_params_file(axis_overrides: dict, log_dir) -> Path:
    """The axes' own amplifier and tube_sim values as one parameter file (``/<axis>/<node>`` sections)."""
    folder = Path(log_dir) if log_dir is not None else Path(tempfile.mkdtemp(prefix="piezo_axes_"))
    folder.mkdir(parents=True, exist_ok=True)
    sections = {f"{ns.rstrip('/')}/{node}": {"ros__parameters": dict(over[node])}
                for ns, over in axis_overrides.items() for node in ("amplifier", "tube_sim") if over.get(node)}
    path = folder / "emulator_axes.yaml"
    path.write_text(json.dumps(sections, indent=1) + "\n")  # JSON is YAML, and every string stays quoted
    return path


def _at_card_rate(driver: dict, added: dict) -> dict:
    """``added``, and with the driver's ``card_rate: follow`` every node's ``sample_rate_hz`` at the card's rate."""
    # refuse: the driver would fail its configure, with the reason in a log the user does not see; say it here.
    rate, note = follow_card_rate({**driver, **added.get("daq_driver", {})}, check_refused=True)
    if note:
        print(f"--hardware daq: {note}", file=sys.stderr, flush=True)
    return {node: {**rate.get(node, {}), **added.get(node, {})} for node in {*rate, *added}}
