"""A two-axis raster scan through the graph's signal chain without ROS, and its images and metrics.

Each axis runs :func:`piezo_bringup.offline_chain.simulate` (the generator, feedforward, amplifier
and tube_sim cores, block by block as the nodes run them) with its own raster trajectory; the axes
share the sample clock and do not couple (the cross-coupling the graph will have is 0 here). The
trajectory reaches the generator as a ``file`` waveform: one frame, played periodically.

**Where the tip really is.** The chain's tube_sim publishes only the measured position, so each
axis is run with an ideal sensor (no noise, no ADC, no low-pass): its ``measured_position`` is then
the tube's true position. The measured position is that true position through the sensor the
tube_sim's parameters describe (``piezo_model.builders.plant.plant_from_params(...).sensor``), fed
from the chain's sample 0: the sensor does not act back on the tube, so this is the chain's own
measured stream, bit for bit (a test checks it). The height is read at the true position
(:class:`piezo_model.sample.TopographyProbe`).

**Steady state.** The chain starts ``lead`` samples before the frame (the end of the previous
frame: its last lines and the slow axis' flyback), at least the flyback and 0.3 s, so that the
start-up step at sample 0 has rung down (the 213 Hz mode decays in about 0.1 s) and the slow
axis has swept its whole range downwards before the frame: every hysteresis play is then where a
periodic scan leaves it.

The y axis' sensor noise is seeded with tube_sim's ``seed`` + 1, so the two axes' noises differ.
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path

import numpy as np
from piezo_bringup.graph import default_params_file
from piezo_bringup.offline_chain import node_parameters, simulate
from piezo_model.builders.plant import plant_from_params
from piezo_model.sample import TopographyProbe

from piezo_experiments.common import DRIVE, FEEDFORWARD
from piezo_experiments.raster.images import DIRECTIONS, measured_image, open_loop_image, truth_image
from piezo_experiments.raster.metrics import pair_metrics

__all__ = ["IDEAL_SENSOR", "RasterRun", "frame_start_sample", "lead_samples", "method_grid", "path_linearity_percent",
           "raster_images", "raster_metrics", "run_axis", "run_metrics", "run_raster"]

#: tube_sim parameters of a sensor that passes the true position through unchanged.
IDEAL_SENSOR = {"sensor_noise_rms": 0.0, "adc_bits": 0, "sensor_bandwidth_hz": 0.0}
MIN_LEAD_S = 0.3
PREVIEW_MARGIN_SAMPLES = 20000   # the FIR inverse's preview keeps its last samples in flight


@dataclasses.dataclass
class RasterRun:
    """The streams of one raster frame (sample k of each array = frame sample k, k < ``scan.image_samples``).

    Attributes
    ----------
    scan : piezo_feedforward.raster.RasterScan
    desired_um, true_um, measured_um : ndarray, shape (2, n)
        x and y: desired, true (the tube's) and measured (the sensor's) position [um].
    topography_um : ndarray, shape (n,)
        Height read at the true position [um].
    index : piezo_feedforward.raster.RasterIndex
        Where each sample belongs in the image.
    path_from : str
        The stream ``true_um`` holds: ``true_position``, or ``measured_position`` where no true
        position exists (the DAQ); the path linearity is then the measured path's.

    """

    scan: object
    desired_um: np.ndarray
    true_um: np.ndarray
    measured_um: np.ndarray
    topography_um: np.ndarray
    index: object
    path_from: str = "true_position"


def lead_samples(scan) -> int:
    """Samples the chain runs before the frame (see the module notes)."""
    return max(scan.flyback_lines * scan.line_samples, int(round(MIN_LEAD_S * scan.sample_rate_hz)))


def frame_start_sample(scan) -> int:
    """The first frame boundary at least :func:`lead_samples` after sample 0: where a stream from 0 images.

    A generator that plays the raster itself (``raster_fast``, ``raster_slow``) and starts at
    ``frame_start_sample(scan) - lead_samples(scan)`` (never negative) puts out, from its own first
    sample on, what :func:`run_axis` plays from its chain's sample 0: the same samples (each a
    function of its index modulo the frame), so the same chain gives the same frame.
    """
    frame = scan.frame_samples
    return -(-lead_samples(scan) // frame) * frame


def run_axis(params: dict, trajectory, lead: int, n: int, work_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """(true, measured) position [um] of frame samples 0 .. n-1 of one axis through the offline chain.

    ``params`` is :func:`piezo_bringup.offline_chain.node_parameters`' result for this axis;
    ``trajectory`` the axis' desired position (a periodic ``Trajectory``), played from frame sample
    ``-lead`` on.
    """
    period = int(trajectory.period_samples)
    table = trajectory.samples(-lead, period)      # chain sample k = frame sample k - lead
    path = Path(work_dir) / f"axis_{id(trajectory)}.npy"
    np.save(path, table)
    p = {node: dict(values) for node, values in params.items()}
    p["trajectory_generator"].update(trajectory="file", waveform_file=str(path), offset_um=0.0, start_sample=0)
    p["tube_sim"].update(IDEAL_SENSOR)
    block = int(p["trajectory_generator"]["block_size"])
    total = lead + n
    stream = simulate(p, total + PREVIEW_MARGIN_SAMPLES + 4 * block)
    true = stream["measured_position"]
    if len(true) < total:
        raise RuntimeError(f"the chain put out {len(true)} samples, {total} were needed")
    sensor = plant_from_params(params["tube_sim"]).sensor
    measured = sensor.process(true[:total])
    return true[lead:total], measured[lead:total]


def run_raster(scan, sample, drive: str, feedforward: str, params_files=(), overrides: dict | None = None,
               z_noise_rms_um: float = 0.0, z_bandwidth_hz: float = 0.0, z_seed: int = 0,
               coupling_x_to_y: float = 0.0, coupling_y_to_x: float = 0.0) -> RasterRun:
    """One frame of ``scan`` over ``sample`` with one method on both axes.

    Parameters
    ----------
    scan : piezo_feedforward.raster.RasterScan
        The raster: the trajectories of both axes.
    sample : piezo_model.sample.Sample
        What is scanned.
    drive : {'voltage', 'charge', 'charge_classic'}
        As ``piezo-experiment --drive`` (charge = the DC-accurate amplifier).
    feedforward : {'dc', 'exact', 'optimal'}
        As ``piezo-experiment --feedforward``.
    params_files : sequence of Path
        Parameter files after the shipped params.yaml (e.g. paper.yaml).
    overrides : dict, optional
        ``{node: {param: value}}`` applied to both axes.
    z_noise_rms_um, z_bandwidth_hz, z_seed, coupling_x_to_y, coupling_y_to_x
        The z signal and the axes' cross-coupling (:class:`piezo_model.sample.TopographyProbe`).

    """
    params = node_parameters([default_params_file(), *params_files], DRIVE[drive], FEEDFORWARD[feedforward],
                             overrides)
    fs = float(params["trajectory_generator"]["sample_rate_hz"])
    if fs != scan.sample_rate_hz:
        raise ValueError(f"the scan is at {scan.sample_rate_hz} Hz, the chain at {fs} Hz")
    lead, n = lead_samples(scan), scan.image_samples
    y_params = {node: dict(values) for node, values in params.items()}
    y_params["tube_sim"]["seed"] = int(params["tube_sim"]["seed"]) + 1
    with tempfile.TemporaryDirectory(prefix="raster_") as work:
        x_true, x_meas = run_axis(params, scan.fast, lead, n, Path(work))
        y_true, y_meas = run_axis(y_params, scan.slow, lead, n, Path(work))
    probe = TopographyProbe(sample, z_noise_rms_um, z_bandwidth_hz, fs, z_seed, coupling_x_to_y, coupling_y_to_x)
    return RasterRun(scan, np.vstack(scan.samples(0, n)), np.vstack([x_true, y_true]), np.vstack([x_meas, y_meas]),
                     probe.process(x_true, y_true), scan.index(0, n))


def raster_images(run: RasterRun, sample) -> dict:
    """``{(kind, direction): Image}`` for kind open_loop, measured, truth and direction trace, retrace."""
    out = {}
    for d in DIRECTIONS:
        out[("open_loop", d)] = open_loop_image(run.scan, run.index, run.topography_um, d)
        out[("measured", d)] = measured_image(run.scan, run.index, run.measured_um[0], run.measured_um[1],
                                              run.topography_um, d)
        out[("truth", d)] = truth_image(run.scan, run.index, run.desired_um[0], run.desired_um[1], sample, d)
    return out


def raster_metrics(images: dict, grating) -> dict:
    """``{kind: pair_metrics}`` for the open-loop and the measured-position images."""
    return {kind: pair_metrics(images[(kind, "trace")], images[(kind, "retrace")], images[("truth", "trace")],
                               images[("truth", "retrace")], grating) for kind in ("open_loop", "measured")}


def path_linearity_percent(run: RasterRun, axis: int = 0, direction: str = "trace") -> float:
    """The tip's own linearity error [% of scan]: max |true - (a + b desired)| over one direction's samples.

    Not an image metric (it needs the true position, which no microscope has): the reference an
    image's edge-based linearity error estimates, and still defined where the image folds (the tip
    moving backwards within a line), where edges go missing and the image gives a lower bound.
    """
    sel = (run.index.line >= 0) & (run.index.retrace == (direction == "retrace"))
    d, t = run.desired_um[axis][sel], run.true_um[axis][sel]
    b, a = np.polyfit(d, t, 1)
    return float(100.0 * np.max(np.abs(t - (a + b * d))) / run.scan.scan_size_um[axis])


def run_metrics(run: RasterRun, sample, images: dict | None = None) -> dict:
    """The metrics of one run, offline or recorded through the graph.

    ``{'open_loop': pair_metrics, 'measured': pair_metrics, 'path_linearity_x_percent', 'path_linearity_y_percent'}``
    (and ``'path_from'``, the stream the path linearity used, where it is not the true position);
    ``images`` is :func:`raster_images` of the run if it was formed already.
    """
    images = raster_images(run, sample) if images is None else images
    out = {**raster_metrics(images, sample),
           "path_linearity_x_percent": path_linearity_percent(run, 0),
           "path_linearity_y_percent": path_linearity_percent(run, 1)}
    if run.path_from != "true_position":
        out["path_from"] = run.path_from
    return out


def method_grid(scans: dict, sample, methods: dict, params_files=(), overrides: dict | None = None,
                progress=None, **probe) -> list[dict]:
    """Metrics of every (method, scan): ``scans`` {label: RasterScan}, ``methods`` {key: (drive, feedforward)}.

    Returns one row per pair: ``{'method', 'scan', 'open_loop': pair_metrics, 'measured': pair_metrics,
    'path_linearity_x_percent', 'path_linearity_y_percent'}``; ``probe`` goes to :func:`run_raster`.
    """
    rows = []
    for label, scan in scans.items():
        for key, (drive, feedforward) in methods.items():
            run = run_raster(scan, sample, drive, feedforward, params_files, overrides, **probe)
            row = {"method": key, "scan": label, **run_metrics(run, sample)}
            rows.append(row)
            if progress:
                progress(row)
    return rows
