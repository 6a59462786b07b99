"""What every ``piezo-experiment`` subcommand shares: names of the methods, parameter files, output."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from piezo_bringup.graph import DEFAULT_NAMESPACE, HARDWARE, default_params_file
from piezo_model.parameters import resolve

__all__ = ["DRIVE", "FEEDFORWARD", "RECORDED", "add_common", "finite_or_fail", "node_params", "params_path",
           "print_json"]

# Command-line names of the methods -> node parameter values.
FEEDFORWARD = {"dc": "dc_gain", "exact": "exact_inverse", "optimal": "optimal_inverse", "iterative": "iterative",
               "dc_gain": "dc_gain", "exact_inverse": "exact_inverse", "optimal_inverse": "optimal_inverse"}
# `--drive charge` means the DC-accurate amplifier, as in the paper's experiments.
DRIVE = {"voltage": "voltage", "charge": "charge_dc_accurate", "charge_dc_accurate": "charge_dc_accurate",
         "charge_classic": "charge"}
DRIVE_CHOICES = ("voltage", "charge", "charge_classic")
#: What a run records (``drive`` only where the emulated amplifier publishes it).
RECORDED = ["desired_position", "amplifier_input", "drive", "measured_position", "tracking", "trajectory",
            "drive_limits"]


def params_path(name: str | None) -> list[Path]:
    """A parameter file given on the command line: a path, or the name of a shipped one (``paper.yaml``)."""
    if not name:
        return []
    path = Path(name)
    if path.exists():
        return [path.resolve()]   # absolute: bag metadata and --resume compare paths
    shipped = default_params_file().parent / name
    if shipped.exists():
        return [shipped]
    raise SystemExit(f"params file {name!r} not found (nor in {shipped.parent})")


def node_params(node: str, params_files, overrides: dict | None = None, namespace: str = DEFAULT_NAMESPACE) -> dict:
    """A node's parameters as the graph of an experiment gives them: shipped params.yaml, then ``params_files``."""
    return resolve(node, namespace, [default_params_file(), *params_files], overrides=overrides or {})


def add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--params", help="ROS 2 parameters YAML applied to the nodes (e.g. config/paper.yaml)")
    p.add_argument("--out", default="out", help="output directory")
    p.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID for the run's graph")
    p.add_argument("--namespace", default=DEFAULT_NAMESPACE, help="namespace of the graph")
    p.add_argument("--hardware", choices=HARDWARE, default="sim",
                   help="sim: our amplifier and tube_sim; external: a DAQ driver already running in the namespace "
                        "(its bags have no drive topic); daq: piezo_daq's driver against its emulator")
    p.add_argument("--hosts", choices=("one", "split"), default="one",
                   help="one: every node on this host; split: two hosts made here (network namespaces and a "
                        "veth link, needs root), the hardware side on host B, the rest on host A")


def print_json(obj: dict) -> None:
    print(json.dumps(obj, sort_keys=False, default=str), flush=True)


def finite_or_fail(result: dict, keys=("rms_error_percent",)) -> int:
    """Exit status of an experiment: 0, or 1 if a headline number is NaN or nothing was compared."""
    for key in keys:
        value = result.get(key)
        if value is None or (isinstance(value, float) and not math.isfinite(value)):
            print(f"result {key} is {value}: the run measured nothing usable", flush=True)
            return 1
    if result.get("samples_compared") == 0:
        print("no sample was compared: the run measured nothing usable", flush=True)
        return 1
    return 0
