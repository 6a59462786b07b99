"""``piezo-experiment analyse BAG``: the report of ``run`` for any recorded bag, ours or ``ros2 bag record``'s.

Nothing is started: the numbers come from the bag alone (:func:`piezo_bringup.analysis.analyse_bag`).
The frequency and the trajectory come from the bag too: from the generator's ``trajectory`` topic
when it was recorded, else from the desired signal (its period estimated on the sample grid).
The window is the one ``run`` measures: ``max(2, ceil(0.3 s * f))`` periods discarded after the
first desired sample the trajectory holds for, then the whole periods in 1 s (at least 3) or
``--periods``, fewer if the recording ends before; it starts on a period boundary of the
trajectory (periods count from sample 0 on the graph's sample clock). Where samples are missing
(a real-time hardware side that underran at its start), the window moves to the first stretch
with both streams complete, the transient again discarded after the gap (:func:`window_start`). The drive comes from
``drive_limits`` (or the ``drive`` topic's quantity); the input is called DC gain when
``amplifier_input`` is a scaled copy of ``desired_position``, feedforward otherwise.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
from piezo_bringup.analysis import (
    REQUIRED_TOPICS,
    AnalysisError,
    analyse_bag,
    bag_topics,
    bag_trajectory,
    missing_topics,
    replay_pace,
    run_window,
)
from piezo_bringup.bagio import BagError, load_waveforms, waveform_typestore
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.errors import ReaderError

from piezo_experiments import figures, paper
from piezo_experiments.common import finite_or_fail, print_json
from piezo_experiments.run_demo import print_run_report

__all__ = ["analyse", "cmd_analyse", "register"]

SETTLE_S = 0.3     # as RunConfig: the transient discarded ...
MEASURE_S = 1.0    # ... and the span measured, in seconds of trajectory
DRIVE_LIMITS_MSGTYPE = "piezo_msgs/msg/DriveLimits"


def _series(loaded: dict, name: str):
    found = [s for topic, s in loaded.items() if topic.rsplit("/", 1)[-1] == name]
    return found[0] if found else None


def _drive_of(bag, loaded: dict) -> str | None:
    """``voltage`` or ``charge``: what the amplifier delivered, from drive_limits or the drive stream."""
    typestore = waveform_typestore()
    try:
        with Reader(bag) as reader:
            conns = [c for c in reader.connections if c.msgtype == DRIVE_LIMITS_MSGTYPE]
            for conn, _, raw in reader.messages(connections=conns) if conns else ():
                return str(typestore.deserialize_cdr(raw, conn.msgtype).drive_quantity) or None
    except (ReaderError, FileNotFoundError, KeyError, ValueError):
        pass
    drive = _series(loaded, "drive")
    return drive.quantity if drive is not None and drive.quantity in ("voltage", "charge") else None


def _is_dc_gain(u: np.ndarray, yd: np.ndarray) -> bool:
    """True if the amplifier input is a fixed multiple of the desired position (u = y_d / G(0))."""
    ok = np.isfinite(u) & np.isfinite(yd)
    if ok.sum() < 2 or not np.any(yd[ok]):
        return False
    gain = float(np.dot(u[ok], yd[ok]) / np.dot(yd[ok], yd[ok]))
    return float(np.max(np.abs(u[ok] - gain * yd[ok]))) <= 1e-9 * float(np.max(np.abs(u[ok])))


def window_start(desired, measured, period: int, discard: int, wanted: int, traj: dict) -> tuple[int, int]:
    """Where the window starts, and how many whole periods it can have there.

    The window lies in a stretch where both desired and measured samples are present, ``discard``
    periods after the stretch begins (a gap, e.g. the underruns of a real-time hardware side that
    starts under load, is a new transient), on a period boundary of the trajectory. The first
    stretch that holds ``wanted`` periods wins, else the one that holds the most.
    """
    lo, hi = max(desired.first_sample, measured.first_sample), min(desired.end_sample, measured.end_sample)
    if hi <= lo:
        return lo, 0
    both = (np.isfinite(desired.samples[lo - desired.first_sample:hi - desired.first_sample])
            & np.isfinite(measured.samples[lo - measured.first_sample:hi - measured.first_sample]))
    edges = np.flatnonzero(np.diff(np.concatenate(([0], both.astype(np.int8), [0]))))
    origin = traj["phase_origin_sample"]
    best = (lo, 0)
    for a, b in zip(edges[::2] + lo, edges[1::2] + lo):
        earliest = max(int(a), traj["holds_from_sample"]) + discard * period
        start = origin + -(-(earliest - origin) // period) * period   # up to a period boundary
        fits = (int(b) - start) // period
        if fits >= wanted:
            return start, fits
        if fits > best[1]:
            best = (start, fits)
    return best


def analyse(bag, periods: int | None = None, first_sample: int | None = None) -> dict:
    """The result dict of ``run`` for a recorded bag, with where its frequency and window came from.

    Raises
    ------
    AnalysisError
        The bag lacks a topic the analysis needs (all missing ones are named), or holds too little.

    """
    bag = Path(bag)
    topics = bag_topics(bag)
    missing = missing_topics(topics)
    if missing:
        raise AnalysisError(f"{bag} has no {', '.join(missing)} topic{'s' if len(missing) > 1 else ''}; a tracking "
                            f"analysis needs {', '.join(REQUIRED_TOPICS)} (the bag holds: "
                            f"{', '.join(sorted(topics)) or 'no topic'})")
    loaded = load_waveforms(bag)
    empty = [t for t in REQUIRED_TOPICS if _series(loaded, t) is None]
    if empty:
        raise AnalysisError(f"{bag}: no message on {', '.join(empty)} (recorded but empty)")
    desired, measured = _series(loaded, "desired_position"), _series(loaded, "measured_position")
    traj = bag_trajectory(bag, desired)
    f, repeat = traj["frequency_hz"], traj["period_samples"]
    # Windows of whole cycles, as analyse_bag's run_window places them: one cycle rounded to the
    # sample grid (the bag's period itself where that is one cycle; a repeat of k > 1 cycles,
    # fs / f not an integer, would count k cycles as one).
    period = repeat if traj["cycles_per_period"] == 1 else int(round(desired.sample_rate / f))
    discard = max(2, math.ceil(SETTLE_S * f))
    wanted = int(periods) if periods else max(3, int(MEASURE_S * f))
    if first_sample is None:
        first_sample, available = window_start(desired, measured, period, discard, wanted, traj)
    else:
        available = (min(desired.end_sample, measured.end_sample) - first_sample) // period
    if available < 1:
        raise AnalysisError(f"{bag}: the recording holds no whole period of both desired and measured samples "
                            f"{discard} periods after its start or a gap (period {period} samples; desired "
                            f"{desired.first_sample}..{desired.end_sample}, {len(desired.gaps)} gaps; measured "
                            f"{measured.first_sample}..{measured.end_sample}, {len(measured.gaps)} gaps)")
    n_periods = min(wanted, available)
    result = analyse_bag(bag, f, discard, n_periods, traj["range_um"], first_sample=first_sample)
    _, _, arrays, _ = run_window(bag, f, discard, n_periods, first_sample)
    drive = _drive_of(bag, loaded)
    dc = _is_dc_gain(arrays["amplifier_input"], arrays["desired_position"])
    result.update({"bag": str(bag), "frequency_hz": f, "period_samples": repeat,
                   "cycles_per_period": traj["cycles_per_period"], "sample_rate_hz": desired.sample_rate,
                   "range_um": traj["range_um"], "trajectory_kind": traj["kind"], "trajectory_source": traj["source"],
                   "window_first_sample": int(first_sample), "drive": drive, "input": "dc" if dc else "feedforward",
                   "method": f"{drive}_{'dc' if dc else 'ff'}" if drive else None})
    try:
        result["replay"] = replay_pace(bag)
    except (AnalysisError, ReaderError, FileNotFoundError, KeyError, ValueError) as exc:
        result["replay"] = {"realtime": None, "reason": str(exc)}
    return result


def replay_line(pace: dict) -> str:
    """What ``ros2 bag play`` of this bag's desired_position would do to a graph (see replay_pace)."""
    if pace.get("realtime") is None:
        return f"replay: not measurable ({pace.get('reason')})"
    head = (f"replay: desired_position recorded at {pace['pace']:.3f}x the sample clock ({pace['signal_s']:.2f} s "
            f"of signal in {pace['recorded_s']:.2f} s, blocks up to {1e3 * pace['max_late_s']:.0f} ms late, "
            f"{1e3 * pace['max_early_s']:.0f} ms early)")
    if pace["realtime"]:
        return head + ": `ros2 bag play` feeds a real-time graph as the generator did"
    return (head + ": a batch recording; `ros2 bag play` would feed a real-time hardware side in bursts (late "
            "samples dropped, far-early ones re-anchor its clock): replay it into a batch graph "
            "(piezo-launch --batch)")


def cmd_analyse(args) -> int:
    try:
        result = analyse(args.bag, args.periods, args.first_sample)
    except (AnalysisError, BagError) as exc:
        print(f"piezo-experiment analyse: {exc}", file=sys.stderr)
        return 1
    method = result["method"]
    label = (paper.METHOD_LABELS.get(method) or f"{result['drive'] or 'unknown'} drive, "
             f"{'DC gain' if result['input'] == 'dc' else 'feedforward'}")
    print(f"{result['bag']}: {result['trajectory_kind']} trajectory at {result['frequency_hz']:g} Hz (period "
          f"{result['period_samples']} samples"
          + (f" = {result['cycles_per_period']} cycles" if result["cycles_per_period"] > 1 else "")
          + f", from the {result['trajectory_source']}); {result['measured_periods']} "
          f"{'cycles' if result['cycles_per_period'] > 1 else 'periods'} from sample {result['window_first_sample']} "
          f"after {result['discarded_periods']} discarded")
    print_run_report(f"{label}, {result['frequency_hz']:g} Hz", result, result["range_um"])
    print(replay_line(result["replay"]))
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        result["figures"] = figures.analysis_figures(result, method or label, out)
        (out / "analysis.json").write_text(json.dumps(result, indent=2, default=str))
    print_json(result)
    return finite_or_fail(result)


def register(sub) -> None:
    p = sub.add_parser("analyse", help="the report of `run` for a recorded bag (ours or ros2 bag record's)")
    p.add_argument("bag", help="bag directory")
    p.add_argument("--periods", type=int, default=None,
                   help="steady-state periods measured (default: the whole periods in 1 s, at least 3)")
    p.add_argument("--first-sample", type=int, default=None,
                   help="first sample of the window (default: after the transient, on a period boundary)")
    p.add_argument("--out", default=None, help="write analysis.json and figures/analysis.png here")
    p.set_defaults(func=cmd_analyse)
