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

With ``daq`` the shipped ``config/daq.yaml`` comes after ``params.yaml`` (:func:`hardware_params_files`):
a sample rate the card makes exactly. When the driver's ``card_rate`` is ``follow``, the run layers ask
the card which rate it makes and give every node that rate (:func:`sample_rate_overrides`).

Every producer holds its first blocks until its readers are matched (``wait_for_subscribers``), and
the generator starts only when the hardware side itself subscribes (``wait_for_topics``): the counts
(:func:`reader_counts`) follow from which nodes run and from the parameters in force, whichever way
they were given (the params files, the overrides), e.g. the recorder's ``topics``. Every override
and every params-file section is checked against the nodes' tables first: an unknown node or
parameter is refused with the valid names (:func:`check_overrides`, :func:`check_params_files`).
"""

from __future__ import annotations

import dataclasses
import difflib
from pathlib import Path

import yaml
from piezo_model.drives import DRIVE_MODES, charge_crossover_hz, model_for_drive
from piezo_model.inverse import MODES as FIR_MODES
from piezo_model.parameters import NODE_PARAMETERS, node_table, resolve, spec, validate

__all__ = [
    "DEFAULT_NAMESPACE", "DRIVE_MODES", "FEEDFORWARD_MODES", "GRAPH_NODE_NAMES", "HARDWARE", "NodeSpec",
    "RECORDER_DEFAULT_TOPICS", "check_overrides", "check_params_files", "default_params_file", "hardware_params_files",
    "positioning_graph", "reader_counts", "sample_rate_overrides", "spec_values", "write_params_file",
]

FEEDFORWARD_MODES = FIR_MODES + ("iterative",)
#: The waveforms the live view reads in its namespace.
VIEW_TOPICS = ("desired_position", "drive", "measured_position")
HARDWARE = ("sim", "external", "daq")
DEFAULT_NAMESPACE = "/piezo"
#: The recorder's default topics: its `topics` parameter's default, from its table.
RECORDER_DEFAULT_TOPICS = tuple(spec("recorder", "topics").default)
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


def hardware_params_files(hardware: str) -> list[Path]:
    """The shipped defaults of a hardware side, given after ``params.yaml`` and before the user's files.

    ``daq``: ``config/daq.yaml``, a sample rate the card makes exactly (62500 Hz; ``params.yaml``'s 63000 Hz
    runs 63011.97 Hz on a 100 MHz timebase). The others: none (``sim`` keeps 63000 Hz).
    """
    return [default_params_file().parent / "daq.yaml"] if hardware == "daq" else []


def sample_rate_overrides(sample_rate_hz: float) -> dict:
    """``{node: {'sample_rate_hz': rate}}`` for every node whose table declares a sample rate (the whole graph)."""
    return {node: {"sample_rate_hz": float(sample_rate_hz)} for node, table in NODE_PARAMETERS.items()
            if any(s.name == "sample_rate_hz" for s in table)}


def spec_values(spec: NodeSpec, params_files, namespace: str = DEFAULT_NAMESPACE) -> dict:
    """The parameters ``spec``'s node will have: the files, then the spec's own values (as the launchers give them)."""
    return resolve(_table_name(spec.name), namespace, params_files, overrides=spec.parameters)


# ROS parameters every rclpy node declares (not in the tables); a params file may set them.
ROS_BUILTIN_PARAMETERS = ("use_sim_time", "qos_overrides", "start_type_description_service")


def _table_name(node: str) -> str:
    """The parameter table of a node name: relays (``relay``, ``relay_2``) share one."""
    return "relay" if node.startswith("relay") else node


def _unknown(what: str, name: str, valid) -> str:
    """Why ``name`` is refused, with the closest valid name and all of them."""
    valid = sorted(valid)
    close = difflib.get_close_matches(name, valid, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return f"unknown {what} {name!r}{hint}; valid: {', '.join(valid)}"


def check_overrides(overrides: dict) -> None:
    """Refuse overrides of unknown nodes or parameters and bad values, with every reason at once.

    Raises
    ------
    ValueError
        Naming each unknown node or parameter with the valid ones, and each bad value.

    """
    reasons = []
    for node, params in overrides.items():
        table_name = _table_name(node)
        if table_name not in NODE_PARAMETERS:
            reasons.append(_unknown("node", node, NODE_PARAMETERS))
            continue
        names = [s.name for s in node_table(table_name)]
        for name, value in params.items():
            if name not in names:
                reasons.append(f"{node}: " + _unknown("parameter", name, names))
                continue
            why = validate(table_name, name, value)
            if why:
                reasons.append(f"{node}.{why}" if why.startswith(name) else f"{node}: {why}")
    if reasons:
        raise ValueError("; ".join(reasons))


def check_params_files(params_files) -> None:
    """Refuse params-file sections of unknown nodes and parameters that no node declares.

    A node-specific section (``/**/tube_sim``, ``/piezo/tube_sim``) may hold only that node's
    parameters; a wildcard section (``/**``, ``/piezo/*``) only parameters some node declares.
    ROS's own (``use_sim_time``, ...) are accepted everywhere.

    Raises
    ------
    ValueError
        Naming the file, the section and each unknown name with the valid ones.

    """
    every = {s.name for table in NODE_PARAMETERS.values() for s in table} | set(ROS_BUILTIN_PARAMETERS)
    reasons = []
    for path in params_files:
        data = yaml.safe_load(Path(path).read_text()) or {}
        if not isinstance(data, dict):
            raise ValueError(f"parameter file {path}: expected a mapping of node sections")
        for key, section in data.items():
            node = str(key).rstrip("/").rsplit("/", 1)[-1]
            body = (section or {}).get("ros__parameters", {}) or {}
            if "*" in node:
                valid = every
            elif _table_name(node) in NODE_PARAMETERS:
                valid = {s.name for s in node_table(_table_name(node))} | set(ROS_BUILTIN_PARAMETERS)
            else:
                reasons.append(f"{path}: section {key!r}: " + _unknown("node", node, NODE_PARAMETERS))
                continue
            for name in body:
                if name not in valid:
                    reasons.append(f"{path}: section {key!r}: " + _unknown("parameter", name, valid - set(
                        ROS_BUILTIN_PARAMETERS)))
    if reasons:
        raise ValueError("; ".join(reasons))


def _check_choices(drive_mode: str, feedforward_mode: str, hardware: str) -> None:
    if drive_mode not in DRIVE_MODES:
        raise ValueError(f"drive_mode must be one of {DRIVE_MODES}, got {drive_mode!r}")
    if feedforward_mode not in FEEDFORWARD_MODES:
        raise ValueError(f"feedforward_mode must be one of {FEEDFORWARD_MODES}, got {feedforward_mode!r}")
    if hardware not in HARDWARE:
        raise ValueError(f"hardware must be one of {HARDWARE}, got {hardware!r}")


def _relative_topics(topics, namespace: str) -> set[str]:
    """Topic names relative to the namespace (absolute ones elsewhere are no reader of the graph)."""
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    out = set()
    for t in topics:
        if not t.startswith("/"):
            out.add(t)
        elif t.startswith(ns + "/"):
            out.add(t[len(ns) + 1:])
    return out


def reader_counts(in_force, with_monitor: bool, with_recorder: bool, feedforward_mode: str, namespace: str,
                  extra_subscribers: dict) -> dict:
    """How many readers each producer of the graph waits for, from the parameters in force.

    Parameters
    ----------
    in_force : callable
        ``in_force(node)`` gives the node's parameters as it will resolve them (files, then overrides).
    with_monitor, with_recorder : bool
        Whether the tracking monitor / the recorder run.
    feedforward_mode : str
        ``iterative`` adds the learner's measured_position subscription.
    namespace : str
        The graph's namespace (the recorder's absolute topic names are resolved against it).
    extra_subscribers : dict
        ``{topic: n}`` readers outside the graph (a test probe).

    Returns
    -------
    dict
        ``wait_for_subscribers`` of the generator, feedforward, amplifier and of the hardware side
        (``measured``).

    """
    recorded = _relative_topics(in_force("recorder")["topics"], namespace) if with_recorder else set()

    def readers(topic: str) -> int:
        return (1 if topic in recorded else 0) + extra_subscribers.get(topic, 0)

    mon = 1 if with_monitor else 0
    gen = in_force("trajectory_generator")
    # The generator's own measured_position subscription (batch-mode flow control).
    flow_control = 0 if gen["realtime"] or gen["max_blocks_ahead"] == 0 else 1
    learning = 1 if feedforward_mode == "iterative" else 0
    return {
        "trajectory_generator": 1 + mon + readers("desired_position"),
        "feedforward": 1 + readers("amplifier_input"),
        "amplifier": 1 + readers("drive"),
        "measured": mon + flow_control + learning + readers("measured_position"),
    }


def positioning_graph(drive_mode: str = "voltage", feedforward_mode: str = "dc_gain", overrides: dict | None = None,
                      with_monitor: bool = True, with_recorder: bool = False, recorder_parameters: dict | None = None,
                      extra_subscribers: dict | None = None, hardware: str = "sim",
                      realtime: bool = False, params_files=(), namespace: str = DEFAULT_NAMESPACE,
                      with_view: bool = False) -> list[NodeSpec]:
    """The graph's nodes with the parameters the choices imply.

    Parameters
    ----------
    drive_mode : {'voltage', 'charge', 'charge_dc_accurate'}
        Amplifier mode; it also selects the model the feedforward inverts (Table 1 or 2).
    feedforward_mode : {'dc_gain', 'exact_inverse', 'optimal_inverse', 'iterative'}
        Feedforward mode.
    overrides : dict, optional
        ``{node_name: {param: value}}`` on top of the params files; checked against the nodes'
        parameter tables (ValueError naming each unknown node or parameter, and each bad value).
    with_monitor, with_recorder : bool
        Include the tracking monitor / the rosbag2 recorder.
    recorder_parameters : dict, optional
        The recorder's parameters (``output``, ``topics``, ``storage``); ``overrides['recorder']`` wins.
    extra_subscribers : dict, optional
        ``{topic: n}`` subscriptions outside the graph (a test probe) that the producers should
        wait for before their first block.
    hardware : {'sim', 'external', 'daq'}
        Who stands on the hardware side (module notes).
    realtime : bool
        Pace the generator and the hardware side by the wall clock.
    params_files : list of path
        The parameter files every node gets, in order: the counts follow the values in force
        (a recorder's ``topics`` set there), and their sections are checked like the overrides.
    namespace : str
        The graph's namespace (which sections of the files apply).
    with_view : bool
        Include the ``live_view`` (the graph over the Foxglove WebSocket protocol). An observer: the
        producers count its subscriptions among the readers they wait for at start (discovery), and
        nothing waits for it once streaming, so a slow view changes nothing upstream.

    """
    _check_choices(drive_mode, feedforward_mode, hardware)
    overrides = {k: dict(v) for k, v in (overrides or {}).items()}
    if recorder_parameters:
        overrides["recorder"] = {**recorder_parameters, **overrides.get("recorder", {})}
    check_overrides(overrides)
    check_params_files(params_files)
    overrides["trajectory_generator"] = {"realtime": realtime, **overrides.get("trajectory_generator", {})}
    realtime = bool(overrides["trajectory_generator"]["realtime"])

    def in_force(node: str) -> dict:
        return resolve(node, namespace, params_files, overrides=overrides.get(node, {}))

    readers = dict(extra_subscribers or {})
    if with_view:
        # Counted among the readers the producers wait for at start (its subscription would otherwise
        # stand in for one of the graph's own, and a burst leave, say, the feedforward without its
        # first blocks); once streaming, nothing waits for it.
        for topic in VIEW_TOPICS:
            readers[topic] = readers.get(topic, 0) + 1
    waits = reader_counts(in_force, with_monitor, with_recorder, feedforward_mode, namespace, readers)
    # The simulated tube's hysteresis follows the amplifier in force (its R_L C_L, Fig. 1(b)).
    amplifier = resolve("amplifier", namespace, params_files,
                        overrides={"drive_mode": drive_mode, **overrides.get("amplifier", {})})
    tube = {"realtime": realtime}
    crossover_hz = charge_crossover_hz(amplifier)
    if crossover_hz > 0:
        tube["charge_crossover_hz"] = crossover_hz
    return _node_specs(drive_mode, feedforward_mode, overrides, waits, with_monitor, with_recorder, hardware,
                       realtime, tube, with_view)


def _node_specs(drive_mode: str, feedforward_mode: str, overrides: dict, waits: dict, with_monitor: bool,
                with_recorder: bool, hardware: str, realtime: bool, tube: dict,
                with_view: bool = False) -> list[NodeSpec]:
    """The specs in start order, each with the graph's values and then the overrides (``tube``: tube_sim's)."""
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
                     params("tube_sim", tube, waits["measured"]), lifecycle=True),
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
        specs.append(NodeSpec("piezo_bringup", "recorder", "recorder", params("recorder", {})))
    if with_view:
        specs.append(NodeSpec("piezo_bringup", "live_view", "live_view", params("live_view", {})))
    # Last, so that everything downstream is up when the first block leaves.
    # In real time the stream starts on the wall clock, so a restarted generator continues ahead of
    # where it stopped (downstream sees a gap, not a rewind).
    gen_base = {"wait_for_topics": chain_up, **({"start_sample": -1} if realtime else {})}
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
