"""Run one experiment through the node graph and analyse it from its rosbag2 bag.

Every run starts the real node executables as separate processes (the same graph description as
the launch file), records what :data:`~piezo_experiments.common.RECORDED` names with the ``recorder``
node, stops the graph, and computes every number from the bag, so any result can be recomputed
from its recording (:func:`piezo_bringup.analysis.analyse_bag`).

Steady state: the first ``max(2, ceil(settle_s * f))`` whole periods are discarded (the lightly
damped 212 Hz mode decays with a 31 ms time constant and the feedforward's causal tail is up to
0.2 s long), then ``periods`` whole periods are measured (by default the whole periods in
``measure_s`` = 1 s, at least 3: ten at 10 Hz, enough to average the sensor noise out of the
hysteresis width). The sample rate and block size are the generator's, as the parameter files set
them (``--hardware daq`` with the driver's ``card_rate: follow``: the rate the card makes).
"""

from __future__ import annotations

import dataclasses
import math
import shutil
import tempfile
from pathlib import Path

from piezo_bringup.analysis import analyse_bag
from piezo_bringup.graph import default_params_file, positioning_graph
from piezo_bringup.graph_run import GraphSession, run_until
from piezo_bringup.launcher import merge_overrides
from piezo_waveform.ros_glue import waveform_qos

from piezo_experiments.common import DRIVE, FEEDFORWARD, RECORDED, node_params
from piezo_experiments.hardware import hardware_side
from piezo_msgs.msg import Waveform

__all__ = ["RunConfig", "graph_overrides", "run_experiment"]


@dataclasses.dataclass
class RunConfig:
    """One run: which drive, which feedforward, which trajectory, how long, on which hardware.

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
    hardware: str = "sim"

    @property
    def discard_periods(self) -> int:
        return max(2, math.ceil(self.settle_s * self.frequency_hz))

    @property
    def measured_periods(self) -> int:
        if self.periods:
            return int(self.periods)
        return max(3, int(self.measure_s * self.frequency_hz))



def graph_overrides(cfg: RunConfig, fs: float, block: int) -> dict:
    """``{node: params}`` the run gives the graph on top of the params files."""
    # Enough signal for the discarded and measured periods plus the feedforward's preview.
    measured_s = (cfg.discard_periods + cfg.measured_periods) / cfg.frequency_hz
    duration_s = measured_s + 0.25 + 2 * block / fs
    traj = {"frequency_hz": cfg.frequency_hz, "duration_s": duration_s, "start_sample": 0}
    traj.update(cfg.trajectory)
    return merge_overrides({"trajectory_generator": traj,
                  "tracking_monitor": {"range_um": cfg.range_um, "discard_periods": cfg.discard_periods}},
                 cfg.overrides)


def run_experiment(cfg: RunConfig, session: GraphSession, namespace: str = "/piezo", log_dir=None,
                   progress=None) -> dict:
    """Run the graph for ``cfg``, record it, analyse the bag; return the result dict."""
    drive = DRIVE[cfg.drive]
    ff = FEEDFORWARD[cfg.feedforward]
    gen = node_params("trajectory_generator", cfg.params_files, cfg.overrides.get("trajectory_generator"))
    fs, block = float(gen["sample_rate_hz"]), int(gen["block_size"])
    period = int(round(fs / cfg.frequency_hz)) if cfg.frequency_hz > 0 else None
    bag_dir = Path(cfg.bag_dir) if cfg.bag_dir else Path(tempfile.mkdtemp(prefix="piezo_bag_")) / "bag"
    if bag_dir.exists():
        shutil.rmtree(bag_dir)
    bag_dir.parent.mkdir(parents=True, exist_ok=True)

    overrides = graph_overrides(cfg, fs, block)
    duration_s = overrides["trajectory_generator"]["duration_s"]
    topics = [t for t in RECORDED if t != "drive" or cfg.hardware == "sim"]
    params_files = [default_params_file()] + [Path(p) for p in cfg.params_files]
    expected_blocks = math.ceil(round(duration_s * fs) / block)
    # The analysis needs measured_position up to this sample; the feedforward's preview keeps the
    # last blocks of the stream in flight, so do not wait for them.
    needed_end = (cfg.discard_periods + cfg.measured_periods) * period
    state = {"measured": 0, "end": 0}

    def on_measured(msg):
        state["measured"] += 1
        state["end"] = max(state["end"], msg.first_sample + len(msg.samples))
        if progress:
            progress(state["measured"], expected_blocks)

    with hardware_side(cfg.hardware, drive, cfg.params_files, overrides, namespace, log_dir) as hw:
        if "sample_rate_hz" in hw.get("trajectory_generator", {}):
            # card_rate follow: the whole graph runs at the card's rate; the run's sample counts follow it.
            fs = float(hw["trajectory_generator"]["sample_rate_hz"])
            period = int(round(fs / cfg.frequency_hz)) if cfg.frequency_hz > 0 else None
            expected_blocks = math.ceil(round(duration_s * fs) / block)
            needed_end = (cfg.discard_periods + cfg.measured_periods) * period
        specs = positioning_graph(drive, ff, merge_overrides(overrides, hw), with_recorder=True, hardware=cfg.hardware,
                                  recorder_parameters={"output": str(bag_dir), "topics": topics},
                                  extra_subscribers={"measured_position": 1}, params_files=params_files,
                                  namespace=namespace)
        wall_s = run_until(session, specs, params_files, lambda: state["end"] >= needed_end, cfg.timeout_s,
                           namespace=namespace, log_dir=log_dir,
                           subscriptions=[(Waveform, f"{namespace}/measured_position", on_measured, waveform_qos())],
                           progress=lambda: f"{state['measured']} of {expected_blocks} blocks measured, up to "
                                            f"sample {state['end']}")
    result = analyse_bag(bag_dir, cfg.frequency_hz, cfg.discard_periods, cfg.measured_periods, cfg.range_um)
    result.update({"drive": cfg.drive, "drive_mode": drive, "feedforward": cfg.feedforward, "feedforward_mode": ff,
                   "frequency_hz": cfg.frequency_hz, "hardware": cfg.hardware, "wall_time_s": round(wall_s, 3),
                   "bag": str(bag_dir), "period_samples": period, "sample_rate_hz": fs, "block_size": block})
    return result
