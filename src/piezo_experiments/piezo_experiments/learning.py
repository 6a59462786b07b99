"""``piezo-experiment ilc`` and the ILC columns of ``table3 --ilc``: learning the input through the graph.

It runs the real node graph as separate processes, records a rosbag2 bag and computes every
published number from it. The last printed line is one JSON object. The learner's progress is read
from its typed ``learning_state`` topic (piezo_msgs/LearningState).

ilc
---
``piezo-experiment ilc --drive D --freq F --iterations N``: the feedforward in ``iterative`` mode
(:mod:`piezo_feedforward.learning`) on the filtered triangle, through the topics with the graph's
latency (the generator runs ``--blocks-ahead`` blocks ahead of the measurement, like the real-time
lead). Every iteration's error is recomputed from the bag: the recorded amplifier_input is
segmented into the runs of identical periods each table produced; per table, the measured
periods after the settling time give the raw rms error (sensor noise included: its rms is the
floor, ``noise_floor_percent``) and the repeatable error (rms of the period-averaged error; also
debiased: the across-period noise variance / M removed). The final numbers are the last table's,
over ``--final-periods`` periods (default: whole periods of at least 40 cycles and 1 s).

A period is the trajectory's whole-sample repeat (``period_samples`` of the JSON): one cycle where
fs / f is an integer, else the fewest whole cycles that are (``cycles_per_period``; 75 Hz at the
NI card's 62 500 S/s: 2500 samples, 3 cycles).
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import matplotlib
import numpy as np
from piezo_bringup.analysis import AnalysisError, complete_windows, load_run
from piezo_bringup.graph import default_params_file, positioning_graph
from piezo_bringup.graph_run import GraphSession, run_until
from piezo_bringup.launcher import merge_overrides
from piezo_feedforward.learning import period_statistics
from piezo_feedforward.trajectories import MAX_CYCLES_PER_PERIOD, whole_sample_repeat
from piezo_waveform.ros_glue import progress_log_qos, waveform_qos

from piezo_experiments.common import (
    DRIVE,
    DRIVE_CHOICES,
    RECORDED,
    add_common,
    finite_or_fail,
    node_params,
    print_json,
    run_params,
)
from piezo_experiments.hardware import hardware_side
from piezo_experiments.records import config_fingerprint
from piezo_msgs.msg import LearningState, Waveform

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402 - after the backend is chosen

__all__ = ["register", "run_ilc", "analyse_ilc_bag", "ilc_columns", "ilc_figure", "cmd_ilc", "noise_floor_percent"]

RANGE_UM = 4.0


def noise_floor_percent(params_files, range_um: float = RANGE_UM) -> float:
    """The sensor noise rms in % of the range: the floor of any raw rms error."""
    return 100.0 * float(node_params("tube_sim", params_files)["sensor_noise_rms"]) / range_um


# ------------------------------------------------------------------------------------ ILC analysis
def analyse_ilc_bag(bag_dir, period_samples: int, settle_samples: int, final_periods: int,
                    range_um: float = RANGE_UM) -> dict:
    """Per-table error statistics of an ILC run, from the bag alone (see module notes)."""
    series = load_run(bag_dir, ["desired_position", "amplifier_input", "measured_position"], optional=())
    yd_s, u_s, y_s = series["desired_position"], series["amplifier_input"], series["measured_position"]
    p = int(period_samples)
    first = max(u_s.first_sample, y_s.first_sample, yd_s.first_sample)
    k0 = -(-first // p)
    k1 = min(u_s.end_sample, y_s.end_sample, yd_s.end_sample) // p
    if k1 - k0 < 2:
        raise AnalysisError(f"bag {bag_dir}: fewer than 2 whole periods recorded")
    # A lost block would split a table's run of identical periods: say what was lost instead.
    complete_windows(series, k0 * p, k1 * p)

    def period(s, k):
        return s.samples[k * p - s.first_sample: (k + 1) * p - s.first_sample]

    yd_ref = period(yd_s, k0)
    runs = []   # [first_k, last_k] of identical u periods
    prev = None
    for k in range(k0, k1):
        uk = period(u_s, k)
        if prev is not None and np.array_equal(uk, prev):
            runs[-1][1] = k
        else:
            runs.append([k, k])
        prev = uk
    tables = [r for r in runs if r[1] > r[0]]   # single periods are cross-fades (or gaps)
    iterations = []
    for i, (ka, kb) in enumerate(tables):
        kstart = ka + math.ceil(settle_samples / p)
        ks = [k for k in range(kstart, kb + 1)
              if np.all(np.isfinite(period(y_s, k))) and np.all(np.isfinite(period(u_s, k)))]
        if len(ks) < 2:
            continue
        y = np.vstack([period(y_s, k) for k in ks])
        st = period_statistics(yd_ref, y, range_um)
        iterations.append({"iteration": i, "table_first_sample": int(ka * p), "periods": len(ks), **st})
    if not iterations:
        raise AnalysisError(f"bag {bag_dir}: no table was measured over 2 settled periods")
    # When learning stops, the best table is sent again: the last table may repeat an earlier one.
    replay_of = None
    last_u = period(u_s, tables[-1][1])
    for i, (_, kb_i) in enumerate(tables[:-1]):
        if np.array_equal(period(u_s, kb_i), last_u):
            replay_of = i
    if replay_of is not None:
        for it in iterations:
            if it["iteration"] == len(tables) - 1:
                it["replay_of"] = replay_of
    ka, kb = tables[-1]
    kstart = max(ka + math.ceil(settle_samples / p), kb + 1 - int(final_periods))
    ks = [k for k in range(kstart, kb + 1) if np.all(np.isfinite(period(y_s, k)))]
    y = np.vstack([period(y_s, k) for k in ks])
    final = period_statistics(yd_ref, y, range_um)
    u_last = period(u_s, kb)
    return {"iterations": iterations, "final": final, "tables": len(tables), "final_table_first_sample": int(ka * p),
            "updates": len(tables) - 1 - (1 if replay_of is not None else 0), "final_replay_of": replay_of,
            "peak_input_v": float(np.max(np.abs(u_s.samples[np.isfinite(u_s.samples)]))),
            "final_table_peak_input_v": float(np.max(np.abs(u_last))),
            "gaps": {"amplifier_input": len(u_s.gaps), "measured_position": len(y_s.gaps)}}


def _ilc_overrides(frequency_hz: float, iterations: int, table_file: Path, blocks_ahead: int,
                   feedforward: dict | None) -> dict:
    """``{node: params}`` of an ILC run on top of the params files."""
    # The period comes from the generator's trajectory topic, the limits from the amplifier's drive_limits.
    ff = {"ilc_max_iterations": int(iterations), "wave_table_file": str(table_file.resolve())}
    ff.update(feedforward or {})
    return {
        "trajectory_generator": {"frequency_hz": float(frequency_hz), "duration_s": 0.0, "start_sample": 0,
                                 "max_blocks_ahead": int(blocks_ahead)},
        "tracking_monitor": {"range_um": RANGE_UM},
        "feedforward": ff,
    }


def _ilc_result(a: dict, drive: str, frequency_hz: float, p: int, iterations: int, floor: float, table_file: Path,
                bag_dir: Path, wall: float) -> dict:
    """The JSON dict of one ILC run from its bag's analysis (:func:`analyse_ilc_bag`) and the noise floor [%]."""
    fin = a["final"]
    return {
        "drive": drive, "drive_mode": DRIVE[drive], "frequency_hz": float(frequency_hz), "period_samples": p,
        "iterations": a["updates"], "max_iterations": int(iterations), "final_table_is_iteration": (
            a["final_replay_of"] if a["final_replay_of"] is not None else a["tables"] - 1),
        "rms_per_iteration": [{k: (round(v, 5) if isinstance(v, float) else v) for k, v in it.items()
                               if k in ("iteration", "raw_rms_percent", "repeatable_rms_percent",
                                        "repeatable_debiased_percent", "periods", "replay_of")}
                              for it in a["iterations"]],
        "initial_raw_rms_percent": a["iterations"][0]["raw_rms_percent"],
        "initial_repeatable_rms_percent": a["iterations"][0]["repeatable_rms_percent"],
        "final_raw_rms_percent": fin["raw_rms_percent"],
        "final_repeatable_rms_percent": fin["repeatable_rms_percent"],
        "final_repeatable_debiased_percent": fin["repeatable_debiased_percent"],
        "final_noise_rms_percent": fin["noise_rms_percent"],
        "final_periods": fin["periods"],
        "noise_floor_percent": floor,
        "raw_to_floor": fin["raw_rms_percent"] / floor if floor else None,
        "repeatable_to_floor": fin["repeatable_rms_percent"] / floor if floor else None,
        "peak_input_v": a["peak_input_v"], "gaps": a["gaps"],
        "wave_table_file": str(table_file) if table_file.exists() else None,
        "bag": str(bag_dir), "wall_time_s": round(wall, 2),
    }


def run_ilc(drive: str, frequency_hz: float, iterations: int = 15, params_files=(), out: Path = Path("out"),
            session=None, domain_id=None, final_periods: int | None = None, blocks_ahead: int = 16,
            feedforward: dict | None = None, namespace: str = "/piezo", timeout_s: float | None = None,
            keep_bag: bool = True, label: str | None = None, hardware: str = "sim") -> dict:
    """One ILC run through the graph (``drive`` as ``piezo-experiment``: voltage, charge, charge_classic).

    Returns the JSON dict of ``piezo-experiment ilc`` (``final_raw_rms_percent``,
    ``final_repeatable_rms_percent``, ``rms_per_iteration``, ``iterations``, ``noise_floor_percent`` ...).
    ``session`` (a :class:`piezo_bringup.graph_run.GraphSession`) may be shared by several runs.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    label = label or f"ilc_{drive}_{frequency_hz:g}Hz"
    gen = node_params("trajectory_generator", params_files)
    fs, block = float(gen["sample_rate_hz"]), int(gen["block_size"])
    # The learner's period is the trajectory's whole-sample repeat (generator and feedforward
    # agree on it through the trajectory topic): k cycles, k = 1 where fs / f is an integer.
    repeat = whole_sample_repeat(frequency_hz, fs)
    if repeat is None:
        raise ValueError(f"{frequency_hz} Hz has no whole-sample repeat within {MAX_CYCLES_PER_PERIOD} cycles "
                         f"at {fs} Hz")
    p, cycles = repeat
    # Default: at least 40 cycles and 1 s, in whole periods.
    final_periods = int(final_periods or -(-max(40, round(frequency_hz)) // cycles))
    bag_dir = out / f"bag_{label}"
    if bag_dir.exists():
        shutil.rmtree(bag_dir)
    table_file = out / f"wave_table_{label}.npy"
    if table_file.exists():
        table_file.unlink()   # learn from the optimal inverse, not from an older run
    overrides = _ilc_overrides(frequency_hz, iterations, table_file, blocks_ahead, feedforward)
    ff_params = node_params("feedforward", params_files, overrides["feedforward"])
    settle_samples = int(round(float(ff_params["ilc_settle_s"]) * fs))
    fade = min(int(ff_params["crossfade_samples"]), p)
    topics = [t for t in RECORDED if t != "drive" or hardware == "sim"] + ["learning_state"]
    state = {"stopped": False, "table_start": 0, "measured_end": 0, "iteration": -1}

    def on_learning(msg: LearningState):
        if msg.state in ("stopped", "replay"):
            state["stopped"] = True
        state["table_start"] = max(state["table_start"], int(msg.table_start_sample))
        state["iteration"] = max(state["iteration"], int(msg.iteration))

    def on_measured(msg):
        state["measured_end"] = max(state["measured_end"], msg.first_sample + len(msg.samples))

    def done():
        need = state["table_start"] + fade + settle_samples + (final_periods + 2) * p + 8 * block
        return state["stopped"] and state["measured_end"] >= need

    own = session is None
    if own:
        session = GraphSession(domain_id, namespace)
    try:
        per_iter_s = (blocks_ahead * block + settle_samples + 4 * p) / fs
        timeout_s = timeout_s or 120.0 + 40.0 * (iterations + 2) * per_iter_s + 20.0 * final_periods * p / fs
        subs = [(Waveform, f"{namespace}/measured_position", on_measured, waveform_qos()),
                (LearningState, f"{namespace}/learning_state", on_learning, progress_log_qos())]
        with hardware_side(hardware, DRIVE[drive], params_files, overrides, namespace, out / "logs" / label) as hw:
            files = [default_params_file(), *params_files]
            specs = positioning_graph(DRIVE[drive], "iterative", merge_overrides(overrides, hw), with_recorder=True,
                                      hardware=hardware, recorder_parameters={"output": str(bag_dir), "topics": topics},
                                      extra_subscribers={"measured_position": 1}, params_files=files,
                                      namespace=namespace)
            wall = run_until(session, specs, files, done, timeout_s,
                             namespace=namespace, log_dir=out / "logs" / label, subscriptions=subs,
                             progress=lambda: f"iteration {state['iteration']}, measured up to "
                                              f"{state['measured_end']}")
    finally:
        if own:
            session.close()
    a = analyse_ilc_bag(bag_dir, p, settle_samples, final_periods, RANGE_UM)
    result = _ilc_result(a, drive, frequency_hz, p, iterations, noise_floor_percent(params_files), table_file,
                         bag_dir, wall)
    result["cycles_per_period"] = cycles
    if not keep_bag:
        shutil.rmtree(bag_dir, ignore_errors=True)
        result["bag"] = None
    return result


def cmd_ilc(args) -> int:
    out = Path(args.out)
    ff = {}
    if args.learning_gain is not None:
        ff["ilc_learning_gain"] = args.learning_gain
    r = run_ilc(args.drive, args.freq, args.iterations, run_params(args, "paper.yaml"), out,
                domain_id=args.domain_id, final_periods=args.final_periods, blocks_ahead=args.blocks_ahead,
                feedforward=ff, namespace=args.namespace, hardware=args.hardware)
    print(f"{args.drive} drive, iterative feedforward, {args.freq:g} Hz ({r['iterations']} updates; final table = "
          f"that of iteration {r['final_table_is_iteration']}):")
    print(f"  {'table':>5} {'raw rms %':>10} {'repeatable %':>13} {'debiased %':>11} {'periods':>8}")
    for it in r["rms_per_iteration"]:
        deb = it.get("repeatable_debiased_percent")
        print(f"  {it['iteration']:>5} {it['raw_rms_percent']:10.3f} {it['repeatable_rms_percent']:13.3f} "
              f"{deb if deb is None else f'{deb:.3f}':>11} {it['periods']:>8}"
              + (f"   (best table {it['replay_of']} sent again)" if "replay_of" in it else ""))
    print(f"  final ({r['final_periods']} periods): raw {r['final_raw_rms_percent']:.3f} %, repeatable "
          f"{r['final_repeatable_rms_percent']:.3f} % (debiased {r['final_repeatable_debiased_percent']:.3f} %); "
          f"noise floor {r['noise_floor_percent']:.3f} % (raw / floor {r['raw_to_floor']:.2f}, repeatable / floor "
          f"{r['repeatable_to_floor']:.2f})")
    (out / f"ilc_{args.drive}_{args.freq:g}Hz.json").write_text(json.dumps(r, indent=2))
    print_json(r)
    return finite_or_fail(r, ("final_raw_rms_percent", "final_repeatable_rms_percent"))


# ------------------------------------------------------------------------ table3 --ilc helpers
def ilc_columns(out: Path, params_files, freqs, iterations: int = 15, session=None, domain_id=None,
                drives=("voltage", "charge"), progress=None, resume: bool = False, hardware: str = "sim",
                namespace: str = "/piezo") -> dict:
    """The ``voltage_ilc`` / ``charge_ilc`` columns of ``table3 --ilc``, each cell one :func:`run_ilc`.

    Returns ``{"table": {f: {"voltage_ilc": raw %, "charge_ilc": raw %}}, "repeatable": {f: {...}},
    "iterations": N, "runs": {key: result}}``; ``OUT/ilc_results.json`` is rewritten after every run.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fingerprint = config_fingerprint(list(params_files), int(iterations), 0.0)
    old = {}
    if resume and (out / "ilc_results.json").exists():
        old = json.loads((out / "ilc_results.json").read_text())
        if old.get("config") != fingerprint:
            old = {}
    own = session is None
    data = {"iterations": int(iterations), "config": fingerprint, "table": {}, "repeatable": {}, "runs": {}}
    try:
        for f in freqs:
            for d in drives:
                key = f"{d}_ilc_{float(f):g}Hz"
                r = old.get("runs", {}).get(key)
                if r is None or not (r.get("bag") and Path(r["bag"]).exists()):
                    if session is None:
                        session = GraphSession(domain_id, namespace)
                    r = run_ilc(d, float(f), iterations, params_files, out / "ilc", session=session, keep_bag=True,
                                hardware=hardware, namespace=namespace)
                data["runs"][key] = r
                data["table"].setdefault(f, {})[f"{d}_ilc"] = r["final_raw_rms_percent"]
                data["repeatable"].setdefault(f, {})[f"{d}_ilc"] = r["final_repeatable_rms_percent"]
                (out / "ilc_results.json").write_text(json.dumps(data, indent=2, default=str))
                if progress:
                    progress(key, r)
    finally:
        if own and session is not None:
            session.close()
    return data


def ilc_figure(runs: dict, path: Path) -> Path:
    """Error versus iteration (raw and repeatable, % of range), one line per ILC run, noise floor dashed."""
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4.2), sharey=True)
    floor = None
    for _key, r in sorted(runs.items(), key=lambda kv: (kv[1]["drive"], kv[1]["frequency_hz"])):
        its = r["rms_per_iteration"]
        x = [it["iteration"] for it in its]
        style = "-" if r["drive"].startswith("charge") else "--"
        lab = f"{r['drive']} {r['frequency_hz']:g} Hz"
        a1.semilogy(x, [it["raw_rms_percent"] for it in its], style, marker=".", lw=1, label=lab)
        a2.semilogy(x, [it["repeatable_rms_percent"] for it in its], style, marker=".", lw=1, label=lab)
        floor = r.get("noise_floor_percent", floor)
    for ax, title in ((a1, "raw rms error (y - y_d)"), (a2, "repeatable error (period-averaged)")):
        if floor:
            ax.axhline(floor, color="k", ls=":", lw=1, label=f"sensor noise {floor:.2f} %")
        ax.set_xlabel("iteration (0 = optimal inverse, eq. 8)")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
    a1.set_ylabel("rms error [% of the 4 um range]")
    a2.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def register(sub) -> None:
    p = sub.add_parser("ilc", help="iterative learning feedforward at one frequency, through the graph")
    p.add_argument("--drive", choices=DRIVE_CHOICES, default="charge")
    p.add_argument("--freq", type=float, default=75.0)
    p.add_argument("--iterations", type=int, default=15, help="most updates of the table")
    p.add_argument("--final-periods", type=int, default=None,
                   help="periods (whole-sample repeats of the trajectory) of the final measurement")
    p.add_argument("--blocks-ahead", type=int, default=16, help="latency: generator blocks ahead of measured")
    p.add_argument("--learning-gain", type=float, default=None)
    add_common(p)
    p.set_defaults(func=cmd_ilc)
