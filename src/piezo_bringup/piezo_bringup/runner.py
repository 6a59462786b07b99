"""Run one experiment through the node graph and analyse it from its rosbag2 bag.

Every run starts the real node executables as separate processes (the same graph
description as the launch file), records ``desired_position``, ``amplifier_input``,
``drive``, ``measured_position`` and ``tracking`` with the ``recorder`` node, stops the
graph, and computes every number from the bag, so any result can be recomputed from
its recording (:func:`analyse_bag`).

Steady state: the first ``max(2, ceil(settle_s * f))`` whole periods are discarded (the
lightly damped 212 Hz mode decays with a 31 ms time constant and the feedforward's
causal tail is up to 0.2 s long), then ``periods`` whole periods are measured (by
default the whole periods in ``measure_s`` = 1 s, at least 3: ten at 10 Hz, enough to
average the sensor noise out of the hysteresis width).
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from piezo_bringup.bagio import load_waveforms
from piezo_bringup.graph import positioning_graph
from piezo_bringup.launcher import GraphError, GraphProcesses, LifecycleClient, localhost_environment
from piezo_bringup.tracking import crossing_fit_half_width, tracking_stats

__all__ = ["RunConfig", "analyse_bag", "run_experiment", "GraphSession", "experiment_domain_id"]

SAMPLE_RATE_HZ = 63000.0
BLOCK_SIZE = 1024
RECORDED = ["desired_position", "amplifier_input", "drive", "measured_position", "tracking"]

# Command-line names of the methods -> node parameter values.
FEEDFORWARD = {"dc": "dc_gain", "exact": "exact_inverse", "optimal": "optimal_inverse",
               "dc_gain": "dc_gain", "exact_inverse": "exact_inverse", "optimal_inverse": "optimal_inverse"}
# `--drive charge` means the DC-accurate amplifier, as in the paper's experiments.
DRIVE = {"voltage": "voltage", "charge": "charge_dc_accurate", "charge_dc_accurate": "charge_dc_accurate",
         "charge_classic": "charge"}


def experiment_domain_id() -> int:
    """The user's ROS_DOMAIN_ID if set, else one derived from the process id (1..100)."""
    if os.environ.get("ROS_DOMAIN_ID"):
        return int(os.environ["ROS_DOMAIN_ID"])
    return 1 + os.getpid() % 100


@dataclasses.dataclass
class RunConfig:
    """One run: which drive, which feedforward, which trajectory, how long.

    ``overrides`` is ``{node_name: {param: value}}`` on top of the params files.
    """

    drive: str = "voltage"
    feedforward: str = "dc"
    frequency_hz: float = 10.0
    periods: int | None = None
    settle_s: float = 0.3
    measure_s: float = 1.0
    trajectory: dict = dataclasses.field(default_factory=dict)
    overrides: dict = dataclasses.field(default_factory=dict)
    params_files: list = dataclasses.field(default_factory=list)
    bag_dir: Path | None = None
    range_um: float = 4.0
    timeout_s: float = 120.0
    label: str = ""

    @property
    def discard_periods(self) -> int:
        return max(2, math.ceil(self.settle_s * self.frequency_hz))

    @property
    def measured_periods(self) -> int:
        if self.periods:
            return int(self.periods)
        return max(3, int(self.measure_s * self.frequency_hz))


def _merge(*dicts) -> dict:
    out: dict = {}
    for d in dicts:
        for node, params in (d or {}).items():
            out.setdefault(node, {}).update(params)
    return out


class GraphSession:
    """rclpy context + probe node used to manage lifecycles and watch progress."""

    def __init__(self, domain_id: int | None = None):
        import rclpy

        self.domain_id = experiment_domain_id() if domain_id is None else domain_id
        self.env = localhost_environment(self.domain_id)
        if os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") and os.environ.get("PIEZO_KEEP_DISCOVERY"):
            self.env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"]
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = self.env["ROS_AUTOMATIC_DISCOVERY_RANGE"]
        os.environ["ROS_DOMAIN_ID"] = str(self.domain_id)
        self.rclpy = rclpy
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, domain_id=self.domain_id,
                   signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node = rclpy.create_node("piezo_experiment", context=self.context)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin(self, seconds: float) -> None:
        self.executor.spin_once(timeout_sec=seconds)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.context)


def run_experiment(cfg: RunConfig, session: GraphSession, namespace: str = "/piezo", log_dir=None,
                   progress=None) -> dict:
    """Run the graph for ``cfg``, record it, analyse the bag; return the result dict."""
    from piezo_waveform.ros_glue import waveform_qos

    from piezo_msgs.msg import Waveform

    drive = DRIVE[cfg.drive]
    ff = FEEDFORWARD[cfg.feedforward]
    fs = SAMPLE_RATE_HZ
    period = int(round(fs / cfg.frequency_hz)) if cfg.frequency_hz > 0 else None
    bag_dir = Path(cfg.bag_dir) if cfg.bag_dir else Path(tempfile.mkdtemp(prefix="piezo_bag_")) / "bag"
    if bag_dir.exists():
        shutil.rmtree(bag_dir)
    bag_dir.parent.mkdir(parents=True, exist_ok=True)

    # Enough signal for the discarded and measured periods plus the feedforward's preview.
    measured_s = (cfg.discard_periods + cfg.measured_periods) / cfg.frequency_hz
    duration_s = measured_s + 0.25 + 2 * BLOCK_SIZE / fs
    traj = {"frequency_hz": cfg.frequency_hz, "duration_s": duration_s, "start_sample": 0}
    traj.update(cfg.trajectory)
    overrides = _merge(
        {"trajectory_generator": traj,
         "tracking_monitor": {"frequency_hz": cfg.frequency_hz, "discard_periods": cfg.discard_periods,
                              "range_um": cfg.range_um},
         "tube_sim": {"realtime": False}},
        cfg.overrides)
    specs = positioning_graph(drive, ff, overrides, with_recorder=True,
                              recorder_parameters={"output": str(bag_dir), "topics": RECORDED},
                              extra_subscribers={"measured_position": 1})
    from piezo_bringup.graph import default_params_file

    params_files = [default_params_file()] + [Path(p) for p in cfg.params_files]
    expected_blocks = math.ceil(round(duration_s * fs) / BLOCK_SIZE)
    # The analysis needs measured_position up to this sample; the feedforward's preview
    # keeps the last blocks of the stream in flight, so do not wait for them.
    needed_end = (cfg.discard_periods + cfg.measured_periods) * period
    progress_state = {"measured": 0, "end": 0}

    def on_measured(msg):
        progress_state["measured"] += 1
        progress_state["end"] = max(progress_state["end"], msg.first_sample + len(msg.samples))

    sub = session.node.create_subscription(Waveform, f"{namespace}/measured_position", on_measured, waveform_qos())
    t0 = time.monotonic()
    procs = GraphProcesses(specs, namespace, params_files, env=session.env, log_dir=log_dir)
    try:
        procs.start(LifecycleClient(session.node, session.executor).activate)
        while progress_state["end"] < needed_end:
            session.spin(0.05)
            procs.check_alive()
            if time.monotonic() - t0 > cfg.timeout_s:
                raise GraphError(f"run timed out after {cfg.timeout_s:.0f} s ({progress_state['measured']} of "
                                 f"{expected_blocks} blocks measured, up to sample {progress_state['end']})")
            if progress:
                progress(progress_state["measured"], expected_blocks)
        # A moment for the recorder to take the same blocks off the wire.
        grace = time.monotonic() + 0.2
        while time.monotonic() < grace:
            session.spin(0.02)
    finally:
        procs.stop()
        session.node.destroy_subscription(sub)
    wall_s = time.monotonic() - t0
    result = analyse_bag(bag_dir, cfg.frequency_hz, cfg.discard_periods, cfg.measured_periods, cfg.range_um)
    result.update({"drive": cfg.drive, "drive_mode": drive, "feedforward": cfg.feedforward, "feedforward_mode": ff,
                   "frequency_hz": cfg.frequency_hz, "wall_time_s": round(wall_s, 3), "bag": str(bag_dir),
                   "period_samples": period})
    return result


RUN_TOPICS = ("desired_position", "measured_position", "amplifier_input", "drive")


def run_window(bag_dir, frequency_hz: float, discard_periods: int, periods: int):
    """The steady-state window of a recorded run, shared by the analysis and the figures.

    Returns ``(start, period, arrays, series)``: the window's first sample and the period
    [samples], ``{topic: samples}`` over ``[start, start + periods * period)`` for the four
    RUN_TOPICS (NaN where a topic has no sample), and the loaded WaveformSeries by topic name.
    """
    loaded = load_waveforms(bag_dir)
    series = {}
    for topic in RUN_TOPICS:
        found = [s for name, s in loaded.items() if name.rsplit("/", 1)[-1] == topic]
        if not found:
            raise GraphError(f"bag {bag_dir} has no {topic} topic (recorded: {sorted(loaded)})")
        series[topic] = found[0]
    period = int(round(series["desired_position"].sample_rate / frequency_hz))
    start = series["desired_position"].first_sample + discard_periods * period
    stop = start + periods * period
    arrays = {}
    for topic, s in series.items():
        out = np.full(stop - start, np.nan)
        a, b = max(start, s.first_sample), min(stop, s.end_sample)
        if b > a:
            out[a - start:b - start] = s.samples[a - s.first_sample:b - s.first_sample]
        arrays[topic] = out
    return start, period, arrays, series


def steady_state_stats(desired, measured, period: int, start: int, range_um: float = 4.0):
    """Tracking statistics of a window of whole periods, with the noise-robust width estimate."""
    return tracking_stats(desired, measured, period, range_um, first_sample=start, phase_origin_sample=start,
                          fit_half_width=crossing_fit_half_width(period))


def analyse_bag(bag_dir, frequency_hz: float, discard_periods: int, periods: int, range_um: float = 4.0) -> dict:
    """Tracking statistics of a recorded run, from the bag alone."""
    start, period, arrays, series = run_window(bag_dir, frequency_hz, discard_periods, periods)
    measured, drive = series["measured_position"], series["drive"]
    desired, u = series["desired_position"], series["amplifier_input"]
    stop = start + periods * period
    if measured.end_sample < stop:
        raise GraphError(f"measured_position ends at sample {measured.end_sample}, the analysis needs {stop} "
                         f"({measured.n_blocks} blocks measured)")
    yd, y, uu, dd = (arrays[t] for t in RUN_TOPICS)
    stats = steady_state_stats(yd, y, period, start, range_um)
    width_um = stats.hysteresis_width_um
    return {
        "rms_error_percent": float(stats.rms_error_percent),
        "max_error_percent": float(stats.max_error_percent),
        "hysteresis_width_percent": float(100 * width_um / range_um),
        "hysteresis_width_um": float(width_um),
        "peak_input_v": float(np.nanmax(np.abs(uu))),
        "peak_drive": float(np.nanmax(np.abs(dd))),
        "drive_unit": drive.unit,
        "discarded_periods": int(discard_periods),
        "measured_periods": int(periods),
        "samples_compared": int(stats.samples_compared),
        "samples_missing": int(stats.samples_missing),
        "blocks": {"desired_position": desired.n_blocks, "amplifier_input": u.n_blocks, "drive": drive.n_blocks,
                   "measured_position": measured.n_blocks},
        "gaps": {"desired_position": len(desired.gaps), "measured_position": len(measured.gaps)},
    }
