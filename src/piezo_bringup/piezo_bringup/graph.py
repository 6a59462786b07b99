"""One description of the positioning graph, shared by the launch file, the launcher, the experiments and tests.

``positioning.launch.py`` turns these specs into launch_ros ``Node``/``LifecycleNode`` actions on a
real ROS 2 install; :mod:`piezo_bringup.launcher` starts the same specs as processes where
launch_ros is not available (here, in tests and experiments). Pure Python: no rclpy, no launch.

Two choices shape the graph:

- ``hardware``: ``sim`` runs our ``amplifier`` and ``tube_sim`` (the emulated hardware side);
  ``external`` leaves them out, for a DAQ driver of your own that subscribes ``amplifier_input``
  and publishes ``measured_position``; ``daq`` runs ``piezo_daq``'s ``daq_driver``.
- ``realtime``: every node paced by the wall clock (the generator ``lead_s`` ahead, the DAQ FIFO on
  its clock), or batch (as fast as the graph goes, with credit-based flow control).

Every producer holds its first blocks until its readers are matched (``wait_for_subscribers``), and
the generator starts only when the hardware side itself subscribes (``wait_for_topics``): the counts
below follow from which nodes run.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import yaml
from piezo_model.drives import DRIVE_MODES, model_for_drive
from piezo_model.inverse import MODES as FIR_MODES
from piezo_model.parameters import node_table, validate

__all__ = [
    "DEFAULT_NAMESPACE", "DRIVE_MODES", "FEEDFORWARD_MODES", "GRAPH_NODE_NAMES", "HARDWARE", "NodeSpec",
    "RECORDER_DEFAULT_TOPICS", "default_params_file", "positioning_graph", "write_params_file",
]

FEEDFORWARD_MODES = FIR_MODES + ("iterative",)
HARDWARE = ("sim", "external", "daq")
DEFAULT_NAMESPACE = "/piezo"
# The recorder's default topics (its `topics` parameter).
RECORDER_DEFAULT_TOPICS = ("desired_position", "amplifier_input", "drive", "measured_position", "tracking")
#: Names a running graph holds in its namespace (a second graph there is refused).
GRAPH_NODE_NAMES = ("trajectory_generator", "feedforward", "amplifier", "tube_sim", "tracking_monitor", "recorder",
                    "daq_driver")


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
    candidate = here.parent / "config" / "params.yaml"
    if candidate.is_file():
        return candidate
    try:
        from ament_index_python.packages import get_package_share_directory  # only on an installed overlay
    except ImportError:
        return candidate
    return Path(get_package_share_directory("piezo_bringup")) / "config" / "params.yaml"


def _check_overrides(overrides: dict) -> None:
    reasons = []
    for node, params in overrides.items():
        table_name = "relay" if node.startswith("relay") else node
        try:
            node_table(table_name)
        except ValueError:
            continue  # a node of another package (a DAQ driver) checks its own
        for name, value in params.items():
            why = validate(table_name, name, value)
            if why:
                reasons.append(f"{node}.{why}" if why.startswith(name) else f"{node}: {why}")
    if reasons:
        raise ValueError("; ".join(reasons))


def positioning_graph(drive_mode: str = "voltage", feedforward_mode: str = "dc_gain", overrides: dict | None = None,
                      with_monitor: bool = True, with_recorder: bool = False, recorder_parameters: dict | None = None,
                      extra_subscribers: dict | None = None, hardware: str = "sim",
                      realtime: bool = False) -> list[NodeSpec]:
    """The graph's nodes with the parameters the choices imply.

    Parameters
    ----------
    drive_mode : {'voltage', 'charge', 'charge_dc_accurate'}
        Amplifier mode; it also selects the model the feedforward inverts (Table 1 or 2).
    feedforward_mode : {'dc_gain', 'exact_inverse', 'optimal_inverse', 'iterative'}
        Feedforward mode.
    overrides : dict, optional
        ``{node_name: {param: value}}`` on top of the params file; checked against the nodes'
        parameter tables (ValueError with every reason).
    with_monitor, with_recorder : bool
        Include the tracking monitor / the rosbag2 recorder.
    recorder_parameters : dict, optional
        The recorder's parameters (``output``, ``topics``, ``storage``).
    extra_subscribers : dict, optional
        ``{topic: n}`` subscriptions outside the graph (a test probe) that the producers should
        wait for before their first block.
    hardware : {'sim', 'external', 'daq'}
        Who stands on the hardware side (module notes).
    realtime : bool
        Pace the generator and the hardware side by the wall clock.

    """
    if drive_mode not in DRIVE_MODES:
        raise ValueError(f"drive_mode must be one of {DRIVE_MODES}, got {drive_mode!r}")
    if feedforward_mode not in FEEDFORWARD_MODES:
        raise ValueError(f"feedforward_mode must be one of {FEEDFORWARD_MODES}, got {feedforward_mode!r}")
    if hardware not in HARDWARE:
        raise ValueError(f"hardware must be one of {HARDWARE}, got {hardware!r}")
    overrides = {k: dict(v) for k, v in (overrides or {}).items()}
    _check_overrides(overrides)
    extra = extra_subscribers or {}
    recorded = set((recorder_parameters or {}).get("topics", RECORDER_DEFAULT_TOPICS)) if with_recorder else set()

    def rec(topic: str) -> int:
        return 1 if topic in recorded else 0

    mon = 1 if with_monitor else 0
    gen = {"realtime": realtime, **overrides.get("trajectory_generator", {})}
    realtime = bool(gen["realtime"])
    # The generator's own measured_position subscription (batch-mode flow control).
    flow_control = 0 if realtime or gen.get("max_blocks_ahead", 1) == 0 else 1
    learning = 1 if feedforward_mode == "iterative" else 0
    waits = {
        "trajectory_generator": 1 + mon + rec("desired_position") + extra.get("desired_position", 0),
        "feedforward": 1 + rec("amplifier_input") + extra.get("amplifier_input", 0),
        "amplifier": 1 + rec("drive") + extra.get("drive", 0),
        "measured": mon + rec("measured_position") + flow_control + learning + extra.get("measured_position", 0),
    }
    # The generator starts its clock only when the hardware side subscribes (it does when active);
    # other readers of its input (recorder, probe) must not count for it.
    chain_up = [f"amplifier_input:{waits['feedforward']}"]
    if hardware == "sim":
        chain_up.append(f"drive:{waits['amplifier']}")

    def params(name: str, base: dict, wait: int | None = None) -> dict:
        merged = dict(base)
        if wait is not None:
            merged["wait_for_subscribers"] = wait
        merged.update(overrides.get(name, {}))
        return merged

    specs = []
    if hardware == "sim":
        specs += [
            NodeSpec("piezo_plant_sim", "tube_sim", "tube_sim",
                     params("tube_sim", {"realtime": realtime}, waits["measured"]), lifecycle=True),
            NodeSpec("piezo_charge_amp", "amplifier", "amplifier",
                     params("amplifier", {"drive_mode": drive_mode}, waits["amplifier"]), lifecycle=True),
        ]
    elif hardware == "daq":
        specs.append(NodeSpec("piezo_daq", "daq_driver", "daq_driver",
                              params("daq_driver", {"drive_mode": drive_mode}, waits["measured"]), lifecycle=True))
    specs.append(NodeSpec("piezo_feedforward", "feedforward", "feedforward",
                          params("feedforward", {"mode": feedforward_mode, "model_file": model_for_drive(drive_mode)},
                                 waits["feedforward"])))
    if with_monitor:
        specs.append(NodeSpec("piezo_bringup", "tracking_monitor", "tracking_monitor", params("tracking_monitor", {})))
    if with_recorder:
        specs.append(NodeSpec("piezo_bringup", "recorder", "recorder", params("recorder", recorder_parameters or {})))
    # Last, so that everything downstream is up when the first block leaves.
    # In real time the stream starts on the wall clock, so a restarted generator continues ahead of
    # where it stopped (downstream sees a gap, not a rewind).
    gen_base = {"wait_for_topics": chain_up, "realtime": realtime, **({"start_sample": -1} if realtime else {})}
    specs.append(NodeSpec("piezo_feedforward", "trajectory_generator", "trajectory_generator",
                          params("trajectory_generator", gen_base, waits["trajectory_generator"])))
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
