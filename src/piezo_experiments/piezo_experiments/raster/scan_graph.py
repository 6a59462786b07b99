"""A raster scan through the node graph: two positioning chains (x, y) and probe_sim, recorded, read back.

The graph (:func:`raster_graphs`), every node its own process as ``ros2 run`` starts it:

- ``/piezo_x``: trajectory_generator (``raster_fast``), feedforward, amplifier, tube_sim (with
  ``true_position``) and the recorder, which keeps every stream of the scan
  (:func:`~.recorded.recorded_topics`, absolute names, the other namespaces' too);
- ``/piezo_y``: the same chain with ``raster_slow`` and no recorder;
- ``/piezo_z``: probe_sim, the height at both true positions.

Both generators get ``params.yaml``, ``config/raster.yaml`` and the run's files in that order, then
the run's line rate (and lines), so they play one raster (:func:`~.recorded.scan_from_generators`
reads it back from their parameters); the run's overrides go to both chains, as offline.

**The same numbers as offline.** :func:`~.offline.run_raster` runs each axis through the offline
chain from frame sample ``-lead`` on; here both generators start at ``frame_start_sample - lead``
(:func:`~.offline.frame_start_sample`), so from its first sample on each chain gets the same
samples, block by block, as offline (the cores only count from their stream's start), and the
frame at ``frame_start_sample`` is the offline frame. The y axis' tube_sim gets the x seed + 1, as
offline; probe_sim's height at the true position is a pure function of it (with its default
z loop and z noise off; with z noise its seed would start at the stream's start, not the frame's).
The metrics of one frame are then those of :func:`~.offline.method_grid` for the same
configuration, exactly (a topic-level test checks it).

Batch mode (the generators paced by the measured position, no wall clock): a run's samples do not
depend on the machine's load, only its duration does.

**With the DAQ** (``hardware='daq'``): the same two chains without amplifier and tube_sim; one
``daq_driver`` in ``/piezo_x`` (``piezo_daq``'s ``config/raster_two_axes.yaml``: both axes, the
height on ai2) drives both and publishes both measured positions and ``/piezo_z/topography``, against
a ``daq_emulator`` with two tubes and the sample (:func:`piezo_experiments.hardware.hardware_side`,
each axis' tube_sim values, the y seed + 1 too, and the run's ``probe_sim`` values). No probe_sim,
no true position: the recorder keeps :func:`~.recorded.recorded_topics` ``('daq')``. The files are
``params.yaml``, ``daq.yaml`` (62.5 kS/s), ``raster.yaml``, ``raster_two_axes.yaml`` (64 x 64
pixels), then the run's (:func:`raster_files`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import shutil
import signal
from collections.abc import Callable
from pathlib import Path

from piezo_bringup.graph import (
    NodeSpec,
    check_overrides,
    default_params_file,
    hardware_params_files,
    positioning_graph,
)
from piezo_bringup.graph_run import GraphSession, run_until
from piezo_bringup.launcher import GraphError, merge_overrides
from piezo_bringup.processes import GraphProcesses
from piezo_model.parameters import resolve
from piezo_waveform.ros_glue import waveform_qos

from piezo_experiments.common import DRIVE, FEEDFORWARD
from piezo_experiments.hardware import hardware_side
from piezo_experiments.raster.offline import PREVIEW_MARGIN_SAMPLES, RasterRun, frame_start_sample, lead_samples
from piezo_experiments.raster.recorded import (
    AXIS_NAMESPACES,
    PROBE_NAMESPACE,
    raster_run_from_bag,
    recorded_topics,
    scan_from_generators,
)
from piezo_msgs.msg import Waveform

__all__ = ["GraphRaster", "NamespacedGraphs", "raster_files", "raster_graphs", "raster_scan", "run_raster_graph",
           "scan_overrides", "two_axes_driver_file", "view_overrides"]

#: The readers of ``topography``: the recorder and the experiment's own probe (it says when the frame is in).
TOPOGRAPHY_READERS = 2


def two_axes_driver_file() -> Path:
    """piezo_daq's ``config/raster_two_axes.yaml`` (source tree or installed share directory)."""
    import piezo_daq

    candidate = Path(piezo_daq.__file__).resolve().parent.parent / "config" / "raster_two_axes.yaml"
    if candidate.is_file():
        return candidate
    from ament_index_python.packages import get_package_share_directory  # only on an installed overlay

    return Path(get_package_share_directory("piezo_daq")) / "config" / "raster_two_axes.yaml"


def raster_files(params_files=(), hardware: str = "sim") -> list[Path]:
    """Parameter files of both chains: the shipped params.yaml and raster.yaml, then the run's.

    With ``hardware='daq'``: params.yaml, daq.yaml (the card's rate), raster.yaml, piezo_daq's
    raster_two_axes.yaml (the driver's two axes and height channel, its raster), then the run's.
    """
    shipped = default_params_file()
    if hardware == "daq":
        return [shipped, *hardware_params_files("daq"), shipped.parent / "raster.yaml", two_axes_driver_file(),
                *[Path(p) for p in params_files]]
    return [shipped, shipped.parent / "raster.yaml", *[Path(p) for p in params_files]]


def scan_overrides(line_rate_hz: float, lines: int | None = None) -> dict:
    """``{'trajectory_generator': {...}}`` that sets the run's raster on both generators."""
    raster = {"raster_line_rate_hz": float(line_rate_hz)}
    if lines:
        raster["raster_lines"] = int(lines)
    return {"trajectory_generator": raster}


def raster_scan(files, overrides: dict | None = None):
    """The raster both generators will play with these files and overrides (ValueError if they differ)."""
    gen = (overrides or {}).get("trajectory_generator", {})
    x, y = (resolve("trajectory_generator", ns, files, overrides=gen) for ns in AXIS_NAMESPACES.values())
    return scan_from_generators(x, y)


@dataclasses.dataclass
class GraphRaster:
    """One raster run through the graph: the nodes per namespace and where the image frame lies.

    Attributes
    ----------
    graphs : dict
        ``{namespace: [NodeSpec, ...]}``, the x graph first (it holds the recorder).
    scan : piezo_feedforward.raster.RasterScan
    stream_first_sample, frame_first_sample : int
        The generators' first sample, and the first sample of the imaged frame.
    duration_s : float
        The generators' signal [s].
    axis_overrides : dict
        ``{axis namespace: overrides}`` each axis' chain got (with the DAQ the emulator's tubes take them).
    hardware : str
        ``sim`` or ``daq``.

    """

    graphs: dict
    scan: object
    stream_first_sample: int
    frame_first_sample: int
    duration_s: float
    axis_overrides: dict = dataclasses.field(default_factory=dict)
    hardware: str = "sim"


def raster_graphs(drive: str, feedforward: str, files, overrides: dict | None, bag_dir,
                  hardware: str = "sim", with_view: bool = False) -> GraphRaster:
    """The graphs of one run of ``drive`` x ``feedforward`` (command-line names), recording to ``bag_dir``.

    ``overrides`` is ``{node: {param: value}}``: the chain nodes' go to both axes (with the raster's
    own, :func:`scan_overrides`), ``probe_sim``'s to probe_sim (with ``hardware='daq'``, to the
    emulator's sample, :func:`run_raster_graph`), ``daq_driver``'s to the driver in ``/piezo_x``.
    ``with_view``: a ``live_view`` in ``/piezo_x`` too, imaging the scan (:func:`view_overrides`).
    """
    overrides = {k: dict(v) for k, v in (overrides or {}).items()}
    probe = overrides.pop("probe_sim", {})
    check_overrides({"probe_sim": probe})
    scan = raster_scan(files, overrides)
    lead = lead_samples(scan)
    frame_first = frame_start_sample(scan)
    gen = resolve("trajectory_generator", AXIS_NAMESPACES["x"], files, overrides=overrides.get("trajectory_generator"))
    fs, block = float(gen["sample_rate_hz"]), int(gen["block_size"])
    # As long as the offline chain runs: the lead, the frame and the feedforward's preview.
    duration_s = (lead + scan.image_samples + PREVIEW_MARGIN_SAMPLES + 4 * block) / fs
    run = {"trajectory_generator": {"start_sample": frame_first - lead, "duration_s": duration_s, "realtime": False}}
    if hardware == "sim":
        run["tube_sim"] = {"publish_true_position": True}
    else:
        # The driver's height goes to the recorder and the experiment's probe, as probe_sim's does.
        run["daq_driver"] = {"height_wait_for_subscribers": TOPOGRAPHY_READERS + with_view}
    x_over = merge_overrides(overrides, run)
    seed = resolve("tube_sim", AXIS_NAMESPACES["x"], files, overrides=x_over.get("tube_sim"))["seed"]
    # The two sensors' noises differ, as offline.
    y_over = merge_overrides(x_over, {"tube_sim": {"seed": int(seed) + 1}})
    y_over.pop("daq_driver", None)
    if with_view:
        x_over = merge_overrides(x_over, view_overrides(scan))
    drive_mode, ff_mode = DRIVE[drive], FEEDFORWARD[feedforward]
    topics = recorded_topics(hardware)
    # With the DAQ the one driver, in x's graph, drives and reads both axes; y's graph has no hardware side.
    x = positioning_graph(drive_mode, ff_mode, x_over, with_monitor=False, with_recorder=True,
                          recorder_parameters={"output": str(bag_dir), "topics": topics}, params_files=files,
                          namespace=AXIS_NAMESPACES["x"], hardware=hardware, with_view=with_view)
    # The recorder in /piezo_x reads y's desired and measured position: y's producers wait for it too.
    y = positioning_graph(drive_mode, ff_mode, y_over, with_monitor=False,
                          extra_subscribers={"desired_position": 1, "measured_position": 1}, params_files=files,
                          namespace=AXIS_NAMESPACES["y"], hardware="sim" if hardware == "sim" else "external")
    graphs = {AXIS_NAMESPACES["x"]: x, AXIS_NAMESPACES["y"]: y}
    if hardware == "sim":
        # The view's height subscription counts too (it would otherwise stand in for the recorder's).
        graphs[PROBE_NAMESPACE] = [NodeSpec("piezo_plant_sim", "probe_sim", "probe_sim",
                                            {"wait_for_subscribers": TOPOGRAPHY_READERS + with_view, **probe},
                                            lifecycle=True)]
    axes = {AXIS_NAMESPACES["x"]: x_over, AXIS_NAMESPACES["y"]: y_over}
    return GraphRaster(graphs, scan, frame_first - lead, frame_first, duration_s, axes, hardware)


def view_overrides(scan) -> dict:
    """The live view's image of ``scan``: its lines and pixels, and history enough for the batch run.

    In batch the generators run ahead of the height by up to 512 blocks (half a million samples):
    the view keeps 2^20 samples of desired x, so every height sample still finds its own.
    """
    return {"live_view": {"image_lines": scan.lines, "image_pixels_per_line": scan.pixels_per_line,
                          "image_topic": f"{PROBE_NAMESPACE}/topography", "history_samples": 1 << 20}}


class NamespacedGraphs:
    """Several graphs, one per namespace, started and stopped as one (what ``run_until`` drives).

    Every process is started first (they boot in parallel), then every managed node is activated
    at once; stopping stops each graph safely (its generator first, its amplifier ramped), in order.
    """

    def __init__(self, graphs: dict, params_files, env: dict | None = None, log_dir=None):
        self.groups = [GraphProcesses(specs, ns, params_files, env=env,
                                      log_dir=None if log_dir is None else Path(log_dir) / ns.strip("/"))
                       for ns, specs in graphs.items()]

    def start(self, lifecycle, activate_timeout_s: float = 30.0) -> None:
        for g in self.groups:
            g.lifecycle = lifecycle
            for spec in g.specs:
                g.start_node(spec)
        managed = [g.fqn(s) for g in self.groups for s in g.specs if s.lifecycle]
        self.check_alive()
        lifecycle.activate_all(managed, activate_timeout_s, alive=self.check_alive)
        self.check_alive()

    def check_alive(self) -> None:
        for g in self.groups:
            g.check_alive()

    def stop(self) -> dict:
        """Every generator interrupted at once, then each graph stopped safely; ``{namespace: exit codes}``."""
        # The sources first, together: each graph's safe stop then finds its generator exiting already.
        for g in self.groups:
            gen = g.procs.get("trajectory_generator")
            if gen is not None and gen.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(gen.pid, signal.SIGINT)
        return {g.namespace: g.stop() for g in self.groups}


def run_raster_graph(session: GraphSession, drive: str, feedforward: str, files, overrides: dict | None, bag_dir,
                     log_dir=None, timeout_s: float | None = None, hardware: str = "sim",
                     after_start: Callable[[object], None] | None = None,
                     cancelled: Callable[[], bool] | None = None, with_view: bool = False) -> tuple[RasterRun, dict]:
    """Run one method over one raster through the graph; ``(RasterRun of the recorded frame, run facts)``.

    ``hardware='daq'``: through the DAQ driver and an emulator this starts for the run and stops after
    it (its log in ``log_dir``). ``after_start`` is called once every node is active (the next run
    may boot then); ``cancelled()`` true ends the run early, the graph stopped safely (GraphError).
    ``with_view``: the run also serves the live view, image included (:func:`raster_graphs`).
    Raises GraphRunning if a graph runs in one of the namespaces, GraphError if a node dies or the
    run times out (``timeout_s``, by default 60 s plus 20 x the signal's duration), LostSamples if
    the bag misses samples of the frame.
    """
    bag_dir = Path(bag_dir)
    if bag_dir.exists():
        shutil.rmtree(bag_dir)
    bag_dir.parent.mkdir(parents=True, exist_ok=True)
    plan = raster_graphs(drive, feedforward, files, overrides, bag_dir, hardware, with_view)
    # The emulator's sample is probe_sim's: the run's probe_sim values go to it.
    emulated = {**plan.axis_overrides[AXIS_NAMESPACES["x"]], "probe_sim": (overrides or {}).get("probe_sim", {})}
    with hardware_side(hardware, DRIVE[drive], files[1:], emulated, AXIS_NAMESPACES["x"], log_dir,
                       axis_overrides=plan.axis_overrides) as hw:
        if hw:
            plan = raster_graphs(drive, feedforward, files, merge_overrides(overrides, hw), bag_dir, hardware,
                                 with_view)
            if plan.scan.sample_rate_hz != raster_scan(files, overrides).sample_rate_hz:
                raise GraphError("--hardware daq: the card makes another rate than the raster was planned at "
                                 "(card_rate: follow); give the card's rate as sample_rate_hz")
        wall_s, blocks = _run_plan(session, plan, files, log_dir, timeout_s, after_start, cancelled)
    run = raster_run_from_bag(bag_dir, plan.scan, plan.frame_first_sample, hardware)
    facts = {"drive": drive, "feedforward": feedforward, "line_rate_hz": plan.scan.line_rate_hz,
             "lines": plan.scan.lines, "pixels_per_line": plan.scan.pixels_per_line,
             "sample_rate_hz": plan.scan.sample_rate_hz, "stream_first_sample": plan.stream_first_sample,
             "frame_first_sample": plan.frame_first_sample, "frame_samples": plan.scan.frame_samples,
             "signal_s": round(plan.duration_s, 4), "wall_time_s": round(wall_s, 3),
             "topography_blocks": blocks, "hardware": hardware, "bag": str(bag_dir)}
    return run, facts


def _run_plan(session: GraphSession, plan: GraphRaster, files, log_dir, timeout_s: float | None,
              after_start=None, cancelled=None) -> tuple[float, int]:
    """Start the plan's graphs, run until the frame's topography is in; ``(wall time [s], topography blocks)``."""
    end = plan.frame_first_sample + plan.scan.image_samples
    state = {"end": 0, "blocks": 0}

    def done() -> bool:
        if cancelled is not None and cancelled():
            raise GraphError(f"cancelled at topography sample {state['end']} of {end}")
        return state["end"] >= end

    def on_topography(msg):
        state["blocks"] += 1
        state["end"] = max(state["end"], msg.first_sample + len(msg.samples))

    namespaces = list(plan.graphs)
    for ns in namespaces[1:]:
        session.check_not_running([s.name for s in plan.graphs[ns]], ns)

    def procs_factory(specs, namespace, params_files, env=None, log_dir=None):
        return NamespacedGraphs(plan.graphs, params_files, env=env, log_dir=log_dir)

    timeout = timeout_s if timeout_s is not None else 60.0 + 20.0 * plan.duration_s
    wall_s = run_until(session, plan.graphs[namespaces[0]], files, done, timeout,
                       namespace=namespaces[0], log_dir=log_dir,
                       subscriptions=[(Waveform, f"{PROBE_NAMESPACE}/topography", on_topography, waveform_qos())],
                       progress=lambda: f"topography up to sample {state['end']} of {end}",
                       procs_factory=procs_factory, after_start=after_start)
    return wall_s, state["blocks"]
