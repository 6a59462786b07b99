"""One description of the positioning graph, shared by the launch file and the process launcher.

``positioning.launch.py`` turns these specs into launch_ros ``Node``/``LifecycleNode``
actions on a real ROS 2 install; :mod:`piezo_bringup.launcher` starts the same specs as
processes where launch_ros is not available (here, in tests and experiments). Pure
Python: no rclpy, no launch import.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import yaml

__all__ = [
    "DRIVE_MODES", "FEEDFORWARD_MODES", "NodeSpec", "default_params_file", "positioning_graph", "write_params_file",
]

DRIVE_MODES = ("voltage", "charge", "charge_dc_accurate")
FEEDFORWARD_MODES = ("dc_gain", "exact_inverse", "optimal_inverse")
DEFAULT_NAMESPACE = "/piezo"
# The recorder's default topics (its `topics` parameter).
RECORDER_DEFAULT_TOPICS = ("desired_position", "amplifier_input", "drive", "measured_position", "tracking")

# The model each drive's feedforward inverts: Table 1 for voltage drive, Table 2 for
# the charge amplifiers (the paper identified Table 2 with the DC-accurate one).
MODEL_FOR_DRIVE = {"voltage": "table1_voltage", "charge": "table2_charge", "charge_dc_accurate": "table2_charge"}


@dataclasses.dataclass(frozen=True)
class NodeSpec:
    """One node of the graph.

    Attributes
    ----------
    package, executable : str
        What ``ros2 run package executable`` starts.
    name : str
        Node name (unique within the namespace).
    parameters : dict
        Parameters set on top of the params file (highest precedence).
    lifecycle : bool
        Managed node: the launcher takes it through configure and activate.

    """

    package: str
    executable: str
    name: str
    parameters: dict = dataclasses.field(default_factory=dict)
    lifecycle: bool = False


def default_params_file() -> Path:
    """The shipped ``config/params.yaml`` (source tree or installed share directory)."""
    here = Path(__file__).resolve().parent
    for candidate in (here.parent / "config" / "params.yaml",):
        if candidate.is_file():
            return candidate
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory("piezo_bringup")) / "config" / "params.yaml"
    except Exception:  # noqa: BLE001 - no ament index: fall back to the source layout
        return here.parent / "config" / "params.yaml"


def positioning_graph(drive_mode: str = "voltage", feedforward_mode: str = "dc_gain",
                      overrides: dict | None = None, with_monitor: bool = True,
                      with_recorder: bool = False, recorder_parameters: dict | None = None,
                      extra_subscribers: dict | None = None) -> list[NodeSpec]:
    """The five nodes (plus optionally the recorder) with the parameters the modes imply.

    Parameters
    ----------
    drive_mode : {'voltage', 'charge', 'charge_dc_accurate'}
        Amplifier mode; it also selects the model the feedforward inverts.
    feedforward_mode : {'dc_gain', 'exact_inverse', 'optimal_inverse'}
        Feedforward mode.
    overrides : dict, optional
        ``{node_name: {param: value}}`` applied on top of the params file.
    with_monitor, with_recorder : bool
        Include the tracking monitor / the rosbag2 recorder.
    recorder_parameters : dict, optional
        The recorder's parameters (``output``, ``topics``, ``storage``).
    extra_subscribers : dict, optional
        ``{topic: n}`` subscriptions outside the graph (a test probe) that the producers
        should wait for before their first block.

    """
    if drive_mode not in DRIVE_MODES:
        raise ValueError(f"drive_mode must be one of {DRIVE_MODES}, got {drive_mode!r}")
    if feedforward_mode not in FEEDFORWARD_MODES:
        raise ValueError(f"feedforward_mode must be one of {FEEDFORWARD_MODES}, got {feedforward_mode!r}")
    overrides = overrides or {}
    extra = extra_subscribers or {}
    recorded = set((recorder_parameters or {}).get("topics", RECORDER_DEFAULT_TOPICS)) if with_recorder else set()

    def rec(topic: str) -> int:
        return 1 if topic in recorded else 0

    mon = 1 if with_monitor else 0
    # Every producer holds its first blocks until all of the graph's readers are matched.
    gen = overrides.get("trajectory_generator", {})
    # The generator's own measured_position subscription (batch-mode flow control).
    flow_control = 0 if gen.get("realtime", False) or gen.get("max_blocks_ahead", 1) == 0 else 1
    waits = {
        "trajectory_generator": 1 + mon + rec("desired_position") + extra.get("desired_position", 0),
        "feedforward": 1 + rec("amplifier_input") + extra.get("amplifier_input", 0),
        "amplifier": 1 + rec("drive") + extra.get("drive", 0),
        "tube_sim": mon + rec("measured_position") + flow_control + extra.get("measured_position", 0),
    }

    # The generator starts its clock only when the amplifier and the simulator subscribe (they do
    # when active); other readers of their inputs (recorder, probe) must not count for them.
    chain_up = [f"amplifier_input:{waits['feedforward']}", f"drive:{waits['amplifier']}"]

    def params(name: str, base: dict) -> dict:
        merged = dict(base)
        if name in waits:
            merged["wait_for_subscribers"] = waits[name]
        merged.update(overrides.get(name, {}))
        return merged

    specs = [
        NodeSpec("piezo_plant_sim", "tube_sim", "tube_sim", params("tube_sim", {}), lifecycle=True),
        NodeSpec("piezo_charge_amp", "amplifier", "amplifier",
                 params("amplifier", {"drive_mode": drive_mode}), lifecycle=True),
        NodeSpec("piezo_feedforward", "feedforward", "feedforward",
                 params("feedforward", {"mode": feedforward_mode, "model_file": MODEL_FOR_DRIVE[drive_mode]})),
    ]
    if with_monitor:
        specs.append(NodeSpec("piezo_bringup", "tracking_monitor", "tracking_monitor",
                              params("tracking_monitor", {})))
    if with_recorder:
        specs.append(NodeSpec("piezo_bringup", "recorder", "recorder",
                              params("recorder", recorder_parameters or {})))
    # Last, so that everything downstream is up when the first block leaves.
    specs.append(NodeSpec("piezo_feedforward", "trajectory_generator", "trajectory_generator",
                          params("trajectory_generator", {"wait_for_topics": chain_up})))
    return specs


class _QuotedStrings(yaml.SafeDumper):
    """Quote every string: ROS's YAML parser reads a bare y/n/on/off as a boolean."""


_QuotedStrings.add_representer(str, lambda d, v: d.represent_scalar("tag:yaml.org,2002:str", v, style="'"))


def write_params_file(path: Path, namespace: str, specs: list[NodeSpec]) -> Path:
    """Write the specs' parameters as a standard ROS 2 parameters YAML (node-qualified)."""
    ns = namespace.rstrip("/")
    data = {f"{ns}/{s.name}": {"ros__parameters": dict(s.parameters)} for s in specs if s.parameters}
    path = Path(path)
    path.write_text(yaml.dump(data, Dumper=_QuotedStrings, sort_keys=True))
    return path
