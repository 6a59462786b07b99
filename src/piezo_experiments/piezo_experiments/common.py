"""What every ``piezo-experiment`` subcommand shares: names of the methods, parameter files, output."""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
import tempfile
from pathlib import Path

from piezo_bringup.graph import (
    DEFAULT_NAMESPACE,
    HARDWARE,
    NodeSpec,
    check_overrides,
    default_params_file,
    hardware_params_files,
    write_params_file,
)
from piezo_model.parameters import parse_overrides, resolve

__all__ = ["DRIVE", "FEEDFORWARD", "RECORDED", "add_common", "finite_or_fail", "node_params", "overrides_file",
           "params_path", "print_json", "run_params"]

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


def overrides_file(items, namespace: str = DEFAULT_NAMESPACE) -> Path:
    """The ``-p node.param:=value`` items as a node-qualified parameter file, checked first.

    The file is named by its content (same ``-p``, same path: ``--resume`` compares paths). Bad
    items, unknown nodes or parameters end the program with status 2 and the valid names.
    """
    try:
        overrides = parse_overrides(items)
        check_overrides(overrides)
    except ValueError as exc:
        print(f"piezo-experiment: -p: {exc}", file=sys.stderr, flush=True)
        raise SystemExit(2) from None
    specs = [NodeSpec("", "", node, values) for node, values in sorted(overrides.items())]
    text = json.dumps([namespace, sorted((s.name, sorted(s.parameters.items())) for s in specs)], default=str)
    folder = Path(tempfile.gettempdir()) / "piezo_experiment_params"
    folder.mkdir(exist_ok=True)
    return write_params_file(folder / f"{hashlib.sha1(text.encode()).hexdigest()[:16]}.yaml", namespace, specs)


def run_params(args: argparse.Namespace, default: str | None = None) -> list[Path]:
    """The run's parameter files after the shipped params.yaml: ``--params`` (or ``default``), then the ``-p`` values.

    With ``--hardware daq`` the shipped ``daq.yaml`` comes first (a sample rate the card makes exactly:
    :func:`piezo_bringup.graph.hardware_params_files`). The ``-p`` values are node-qualified, so they win
    over ``--params``; what an experiment sets itself (its trajectory, duration) wins over both.
    """
    files = hardware_params_files(getattr(args, "hardware", "sim")) + params_path(args.params or default)
    items = getattr(args, "param", None)
    if items:
        files.append(overrides_file(items, getattr(args, "namespace", DEFAULT_NAMESPACE)))
    return files


def node_params(node: str, params_files, overrides: dict | None = None, namespace: str = DEFAULT_NAMESPACE) -> dict:
    """A node's parameters as the graph of an experiment gives them: shipped params.yaml, then ``params_files``."""
    return resolve(node, namespace, [default_params_file(), *params_files], overrides=overrides or {})


def add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--params", help="ROS 2 parameters YAML applied to the nodes (e.g. config/paper.yaml)")
    p.add_argument("-p", "--param", action="append", metavar="NODE.PARAM:=VALUE",
                   help="set a node's parameter, on top of --params (repeatable; unknown names are refused)")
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
