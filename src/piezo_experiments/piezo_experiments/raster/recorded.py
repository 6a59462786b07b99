"""A raster recorded through the graph (pure): its topics, its scan, and the frame read back from the bag.

The graph of ``piezo-experiment raster`` has one positioning chain per axis, in ``/piezo_x`` (the
fast axis) and ``/piezo_y`` (the slow axis), each ``tube_sim`` publishing ``true_position``
beside ``measured_position``, and ``probe_sim`` in ``/piezo_z`` reading the height at both true
positions. The recorder keeps, per axis, ``desired_position``, ``measured_position`` and
``true_position``, and ``/piezo_z/topography``: every stream an image needs, on the shared
sample clock.

With the DAQ (``--hardware daq``) the driver in ``/piezo_x`` drives both axes and reads the height
(``/piezo_z/topography``, sample-aligned with both measured positions); nothing publishes a true
position, so the recorder keeps desired and measured position only, and the frame's "true" path is
the measured one (:data:`PATH_FROM`).

:func:`raster_run_from_bag` turns one recorded frame into the :class:`~.offline.RasterRun` that
the offline chain builds, so that both go through the same image and metric functions
(:func:`~.offline.run_metrics`).
"""

from __future__ import annotations

import numpy as np
from piezo_bringup.analysis import AnalysisError, complete_windows
from piezo_bringup.bagio import load_waveforms
from piezo_feedforward.raster import RasterScan

from piezo_experiments.raster.offline import RasterRun

__all__ = ["AXIS_NAMESPACES", "PATH_FROM", "PROBE_NAMESPACE", "STREAMS", "nearest_line_rate_hz", "raster_run_from_bag",
           "recorded_topics", "scan_from_generators", "streams"]

#: The fast (x) and the slow (y) axis' graphs.
AXIS_NAMESPACES = {"x": "/piezo_x", "y": "/piezo_y"}
#: probe_sim's namespace (its x_topic and y_topic default to the axes' true_position).
PROBE_NAMESPACE = "/piezo_z"
#: What an image needs from each axis (with the simulated tubes).
STREAMS = ("desired_position", "measured_position", "true_position")
#: Which stream gives the tip's path (``RasterRun.true_um``, the path linearity) per hardware side.
PATH_FROM = {"sim": "true_position", "daq": "measured_position"}

# RasterScan's arguments from the generator's raster_* parameters: the same on both axes (size and
# offset are per axis).
_SHARED = ("lines", "pixels_per_line", "line_rate_hz", "fast_shape", "slow_shape", "step_fraction", "flyback_lines")


def streams(hardware: str = "sim") -> tuple[str, ...]:
    """The streams recorded per axis: with ``daq`` no ``true_position`` (the driver has none)."""
    return tuple(s for s in STREAMS if s != "true_position" or PATH_FROM[hardware] == "true_position")


def recorded_topics(hardware: str = "sim") -> list[str]:
    """The absolute topics the raster's recorder keeps: :func:`streams` per axis, then the topography."""
    return [f"{ns}/{s}" for ns in AXIS_NAMESPACES.values() for s in streams(hardware)] + \
        [f"{PROBE_NAMESPACE}/topography"]


def nearest_line_rate_hz(line_rate_hz: float, sample_rate_hz: float, multiple: int = 4) -> float:
    """The line rate nearest ``line_rate_hz`` whose line is a whole ``multiple`` of samples at ``sample_rate_hz``.

    The raster's smoothed fast axis needs a multiple of 4 samples per line
    (:class:`piezo_feedforward.raster.RasterScan`): 75 Hz is 833.3 samples at the DAQ's 62.5 kS/s,
    and becomes 62500 / 832 = 75.12 Hz; a rate that already fits is returned unchanged.
    """
    line_samples = max(multiple, multiple * round(sample_rate_hz / line_rate_hz / multiple))
    exact = sample_rate_hz / line_samples
    return float(line_rate_hz) if abs(exact - line_rate_hz) <= 1e-9 * line_rate_hz else exact


def scan_from_generators(x_params: dict, y_params: dict) -> RasterScan:
    """The raster the two generators play, from their parameters (``raster_*``, ``harmonics``, the rate).

    Raises ValueError when they do not play one raster (a shared value differs, or they are not
    ``raster_fast`` and ``raster_slow``).
    """
    if (x_params["trajectory"], y_params["trajectory"]) != ("raster_fast", "raster_slow"):
        raise ValueError(f"the x generator must play raster_fast and the y generator raster_slow, got "
                         f"{x_params['trajectory']!r} and {y_params['trajectory']!r}")
    shared = [f"raster_{k}" for k in _SHARED] + ["harmonics", "sample_rate_hz", "block_size"]
    differ = [f"{k} ({x_params[k]!r} on x, {y_params[k]!r} on y)" for k in shared if x_params[k] != y_params[k]]
    if differ:
        raise ValueError("the two generators play different rasters: " + ", ".join(differ))
    return RasterScan(**{k: x_params[f"raster_{k}"] for k in _SHARED},
                      scan_size_um=(x_params["raster_scan_size_um"], y_params["raster_scan_size_um"]),
                      offset_um=(x_params["raster_offset_um"], y_params["raster_offset_um"]),
                      harmonics=x_params["harmonics"], sample_rate_hz=x_params["sample_rate_hz"])


def raster_run_from_bag(bag_dir, scan: RasterScan, frame_first_sample: int, hardware: str = "sim") -> RasterRun:
    """The frame that starts at ``frame_first_sample`` (a multiple of the frame) as a :class:`RasterRun`.

    ``hardware`` says what was recorded (:func:`recorded_topics`); with ``daq`` the run's true path
    is its measured path (``RasterRun.path_from``).

    Raises
    ------
    piezo_bringup.analysis.LostSamples
        A stream misses samples of the frame (named, with the ranges).
    piezo_bringup.analysis.AnalysisError
        A topic has no message at all.
    piezo_bringup.bagio.BagError
        The bag holds none of the topics.

    """
    if frame_first_sample % scan.frame_samples:
        raise ValueError(f"frame_first_sample {frame_first_sample} is not on a frame boundary "
                         f"(frames of {scan.frame_samples} samples)")
    topics = recorded_topics(hardware)
    series = load_waveforms(bag_dir, topics)
    n = scan.image_samples
    # Every topic must hold the whole frame: a lost block would leave pixels of one image empty.
    arrays = complete_windows({t: series[t] for t in topics if t in series}, frame_first_sample,
                              frame_first_sample + n, topics)
    missing = [t for t in topics if t not in arrays]
    if missing:
        raise AnalysisError(f"bag {bag_dir} has no messages on {', '.join(missing)}")

    def axes(stream: str) -> np.ndarray:
        return np.vstack([arrays[f"{ns}/{stream}"] for ns in AXIS_NAMESPACES.values()])

    path = PATH_FROM[hardware]
    return RasterRun(scan, axes("desired_position"), axes(path), axes("measured_position"),
                     arrays[f"{PROBE_NAMESPACE}/topography"], scan.index(frame_first_sample, n), path_from=path)
