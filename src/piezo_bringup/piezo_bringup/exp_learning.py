"""``piezo-experiment identify`` and ``piezo-experiment ilc``: learning the plant and the input.

Both run the real node graph as separate processes, record a rosbag2 bag and compute every
published number from it. The last printed line is one JSON object.

identify
--------
Excites the plant through the graph with the small-signal periodic multisine (or chirp) of
``piezo-experiment frf`` (:func:`piezo_bringup.exp_characterise.design_excitation`: its level keeps
the drive within ``--level`` of the amplifier's voltage and slew limits, the output within the
ADC range and |u| <= 10 V), estimates the FRF amplifier_input -> measured_position with coherence
(:func:`piezo_bringup.frf.periodic_frf`), removes the sampling (the measured response is the ZOH
sampled system; it is multiplied by G_ref(j w) / G_ref,zoh(e^{j w T}) of a reference model, first
the shipped table, then the fitted model itself, :func:`piezo_bringup.identify.remove_zoh`) and fits
a continuous rational model of ``--zeros``/``--poles`` (default 4 / 6, eq. 9) by Sanathanan-Koerner
iterations refined by least squares on log-magnitude and phase (:mod:`piezo_bringup.identify`).
The model YAML (``--out FILE.yaml``) is a continuous zpk in rad/s like Tables 1-2, loadable by the
feedforward node (``model_file:=FILE.yaml``); its ``amplifier`` section is the shipped table's
(gain, drive unit) with the identified poles nearest the shipped amplifier poles named as the
amplifier's (the file format requires them to be among the poles; the amplifier node keeps its own
model unless pointed at this file).

``--truth-resonance-shift`` / ``--truth-damping-scale`` set the simulator's truth (tube_sim
parameters, on top of ``--params``) and make the command report the identified lightly damped
poles and zeros against the truth's; ``--validate-freqs`` then also runs the optimal-inverse
feedforward with the identified model and with the true model (same weights) at those frequencies
and reports the ratio of their rms errors.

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
over ``--final-periods`` periods (default max(40, 1 s)).
"""

from __future__ import annotations

import json
import math
import shutil
import time
from pathlib import Path

import numpy as np

__all__ = ["register", "run_ilc", "analyse_ilc_bag", "ilc_columns", "ilc_figure", "cmd_ilc", "cmd_identify",
           "noise_floor_percent"]

RANGE_UM = 4.0
FS = 63000.0


def _params_value(params_files, node: str, key: str, default):
    """A node parameter as the params files set it (node section or wildcard), else ``default``."""
    import yaml

    from piezo_bringup.graph import default_params_file

    value = default
    for path in [default_params_file()] + [Path(p) for p in params_files]:
        data = yaml.safe_load(Path(path).read_text()) or {}
        for section, body in data.items():
            name = section.rsplit("/", 1)[-1]
            if name in ("**", node) and key in (body or {}).get("ros__parameters", {}):
                value = body["ros__parameters"][key]
    return value


def noise_floor_percent(params_files, range_um: float = RANGE_UM) -> float:
    """The sensor noise rms in % of the range: the floor of any raw rms error."""
    return 100.0 * float(_params_value(params_files, "tube_sim", "sensor_noise_rms", 0.02)) / range_um


# ------------------------------------------------------------------------------------ graph run
def _graph_run(specs, session, namespace: str, params_files, log_dir, done, timeout_s: float, diag_cb=None,
               measured_cb=None) -> float:
    """Start the graph, spin until ``done()`` is true, stop it. Returns the wall time."""
    from diagnostic_msgs.msg import DiagnosticArray
    from piezo_waveform.ros_glue import waveform_qos

    from piezo_bringup.graph import default_params_file
    from piezo_bringup.launcher import GraphError, GraphProcesses, LifecycleClient
    from piezo_msgs.msg import Waveform

    subs = [session.node.create_subscription(Waveform, f"{namespace}/measured_position",
                                             measured_cb or (lambda _m: None), waveform_qos())]
    if diag_cb is not None:
        subs.append(session.node.create_subscription(DiagnosticArray, "/diagnostics", diag_cb, 100))
    t0 = time.monotonic()
    procs = GraphProcesses(specs, namespace, [default_params_file()] + [Path(p) for p in params_files],
                           env=session.env, log_dir=log_dir)
    try:
        procs.start(LifecycleClient(session.node, session.executor).activate)
        while not done():
            session.spin(0.05)
            procs.check_alive()
            if time.monotonic() - t0 > timeout_s:
                raise GraphError(f"run timed out after {timeout_s:.0f} s")
    finally:
        procs.stop()
        for s in subs:
            session.node.destroy_subscription(s)
    return time.monotonic() - t0


def _specs(drive_mode: str, overrides: dict, bag_dir: Path, extra_measured: int = 0):
    from piezo_bringup.graph import positioning_graph
    from piezo_bringup.runner import RECORDED

    rec = {"output": str(bag_dir), "topics": RECORDED}
    specs = positioning_graph(drive_mode, "optimal_inverse", overrides, with_recorder=True, recorder_parameters=rec,
                              extra_subscribers={"measured_position": 1})
    if extra_measured:
        tube = next(s for s in specs if s.name == "tube_sim")
        wait = int(tube.parameters.get("wait_for_subscribers", 0)) + extra_measured
        overrides = {**overrides, "tube_sim": {**overrides.get("tube_sim", {}), "wait_for_subscribers": wait}}
        specs = positioning_graph(drive_mode, "optimal_inverse", overrides, with_recorder=True,
                                  recorder_parameters=rec, extra_subscribers={"measured_position": 1})
    return specs


# ------------------------------------------------------------------------------------ ILC analysis
def analyse_ilc_bag(bag_dir, period_samples: int, settle_samples: int, final_periods: int,
                    range_um: float = RANGE_UM) -> dict:
    """Per-table error statistics of an ILC run, from the bag alone (see module notes)."""
    from piezo_feedforward.learning import period_statistics

    from piezo_bringup.bagio import load_waveforms

    series = load_waveforms(bag_dir)

    def get(topic):
        for name, s in series.items():
            if name.rsplit("/", 1)[-1] == topic:
                return s
        raise RuntimeError(f"bag {bag_dir} has no {topic}")

    yd_s, u_s, y_s = get("desired_position"), get("amplifier_input"), get("measured_position")
    p = int(period_samples)
    first = max(u_s.first_sample, y_s.first_sample, yd_s.first_sample)
    k0 = -(-first // p)
    k1 = min(u_s.end_sample, y_s.end_sample, yd_s.end_sample) // p
    if k1 - k0 < 2:
        raise RuntimeError(f"bag {bag_dir}: fewer than 2 whole periods recorded")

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
        raise RuntimeError(f"bag {bag_dir}: no table was measured over 2 settled periods")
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


def run_ilc(drive: str, frequency_hz: float, iterations: int = 15, params_files=(), out: Path = Path("out"),
            session=None, domain_id=None, final_periods: int | None = None, blocks_ahead: int = 16,
            feedforward: dict | None = None, namespace: str = "/piezo", timeout_s: float | None = None,
            keep_bag: bool = True, label: str | None = None) -> dict:
    """One ILC run through the graph (``drive`` as ``piezo-experiment``: voltage, charge, charge_classic).

    Returns the JSON dict of ``piezo-experiment ilc`` (``final_raw_rms_percent``,
    ``final_repeatable_rms_percent``, ``rms_per_iteration``, ``iterations``, ``noise_floor_percent`` ...).
    ``session`` (a :class:`piezo_bringup.runner.GraphSession`) may be shared by several runs.
    """
    from piezo_bringup.runner import DRIVE, GraphSession

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    label = label or f"ilc_{drive}_{frequency_hz:g}Hz"
    fs = FS
    ratio = fs / frequency_hz
    p = int(round(ratio))
    if abs(ratio - p) > 1e-9 * ratio:
        raise ValueError(f"{frequency_hz} Hz has no integer period at {fs} Hz")
    final_periods = int(final_periods or max(40, round(frequency_hz)))
    bag_dir = out / f"bag_{label}"
    if bag_dir.exists():
        shutil.rmtree(bag_dir)
    table_file = out / f"wave_table_{label}.npy"
    if table_file.exists():
        table_file.unlink()   # learn from the optimal inverse, not from an older run
    ff = {"mode": "iterative", "trajectory_frequency_hz": float(frequency_hz), "ilc_max_iterations": int(iterations),
          "wave_table_file": str(table_file.resolve())}
    # The learned input respects the amplifier's own limits (the feedforward's copies of them).
    for key, default in (("output_voltage_limit", 200.0), ("output_current_limit", 0.1), ("load_capacitance_f", 15e-9)):
        ff[key] = float(_params_value(params_files, "amplifier", key, default))
    ff.update(feedforward or {})
    settle_samples = int(round(float(ff.get("ilc_settle_s", 0.05)) * fs))
    fade = min(int(_params_value(params_files, "feedforward", "crossfade_samples", 630)), p)
    overrides = {
        "trajectory_generator": {"frequency_hz": float(frequency_hz), "duration_s": 0.0, "start_sample": 0,
                                 "max_blocks_ahead": int(blocks_ahead)},
        "tracking_monitor": {"frequency_hz": float(frequency_hz), "range_um": RANGE_UM},
        "tube_sim": {"realtime": False},
        "feedforward": ff,
    }
    specs = _specs(DRIVE[drive], overrides, bag_dir, extra_measured=1)
    state = {"stopped": False, "table_start": 0, "measured_end": 0, "iteration": -1}

    def on_diag(msg):
        for st in msg.status:
            if "feedforward" not in st.name:
                continue
            vals = {kv.key: kv.value for kv in st.values}
            if vals.get("ilc_state") in ("stopped", "replay"):
                state["stopped"] = True
            if "ilc_table_start_sample" in vals:
                state["table_start"] = max(state["table_start"], int(float(vals["ilc_table_start_sample"])))
            if "ilc_iteration" in vals:
                state["iteration"] = max(state["iteration"], int(float(vals["ilc_iteration"])))

    def on_measured(msg):
        state["measured_end"] = max(state["measured_end"], msg.first_sample + len(msg.samples))

    def done():
        need = state["table_start"] + fade + settle_samples + (final_periods + 2) * p + 8 * 1024
        return state["stopped"] and state["measured_end"] >= need

    own = session is None
    if own:
        session = GraphSession(domain_id)
    try:
        per_iter_s = (blocks_ahead * 1024 + settle_samples + 4 * p) / fs
        timeout_s = timeout_s or 120.0 + 40.0 * (iterations + 2) * per_iter_s + 20.0 * final_periods * p / fs
        wall = _graph_run(specs, session, namespace, params_files, out / "logs" / label, done, timeout_s,
                          diag_cb=on_diag, measured_cb=on_measured)
    finally:
        if own:
            session.close()
    a = analyse_ilc_bag(bag_dir, p, settle_samples, final_periods, RANGE_UM)
    floor = noise_floor_percent(params_files)
    fin = a["final"]
    result = {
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
    if not keep_bag:
        shutil.rmtree(bag_dir, ignore_errors=True)
        result["bag"] = None
    return result


def cmd_ilc(args) -> int:
    from piezo_bringup.experiment import params_path, print_json

    out = Path(args.out)
    ff = {}
    if args.learning_gain is not None:
        ff["ilc_learning_gain"] = args.learning_gain
    r = run_ilc(args.drive, args.freq, args.iterations, params_path(args.params or "paper.yaml"), out,
                domain_id=args.domain_id, final_periods=args.final_periods, blocks_ahead=args.blocks_ahead,
                feedforward=ff)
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
    return 0


# ------------------------------------------------------------------------ table3 --ilc helpers
def ilc_columns(out: Path, params_files, freqs, iterations: int = 15, session=None, domain_id=None,
                drives=("voltage", "charge"), progress=None, resume: bool = False) -> dict:
    """The ``voltage_ilc`` / ``charge_ilc`` columns of ``table3 --ilc``, each cell one :func:`run_ilc`.

    Returns ``{"table": {f: {"voltage_ilc": raw %, "charge_ilc": raw %}}, "repeatable": {f: {...}},
    "iterations": N, "runs": {key: result}}``; ``OUT/ilc_results.json`` is rewritten after every run.
    """
    from piezo_bringup.runner import GraphSession

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    from piezo_bringup.exp_table3 import config_fingerprint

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
                        session = GraphSession(domain_id)
                    r = run_ilc(d, float(f), iterations, params_files, out / "ilc", session=session, keep_bag=True)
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
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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


# --------------------------------------------------------------------------------- identify
def cmd_identify(args) -> int:
    from piezo_bringup import identify

    return identify.cmd_identify(args)


def register(sub, common) -> None:
    p = sub.add_parser("identify", help="identify a rational model (eq. 9) through the topics; write its YAML")
    p.add_argument("--drive", choices=["voltage", "charge", "charge_classic"], default="voltage")
    p.add_argument("--excitation", choices=["multisine", "chirp"], default="multisine")
    p.add_argument("--f-min", type=float, default=10.0)
    p.add_argument("--f-max", type=float, default=5000.0)
    p.add_argument("--lines", type=int, default=120)
    p.add_argument("--period-s", type=float, default=0.5)
    p.add_argument("--periods", type=int, default=8)
    p.add_argument("--level", type=float, default=0.5, help="fraction of the amplifier/ADC limits used")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--zeros", type=int, default=4)
    p.add_argument("--poles", type=int, default=6)
    p.add_argument("--hysteresis", action="store_true", help="keep the tube_sim's hysteresis on")
    p.add_argument("--truth-resonance-shift", type=float, default=None,
                   help="tube_sim truth_resonance_shift (and compare the identified model with that truth)")
    p.add_argument("--truth-damping-scale", type=float, default=None, help="tube_sim truth_damping_scale")
    p.add_argument("--validate-freqs", type=float, nargs="*", default=None,
                   help="with a known truth: feedforward with the identified vs the true model at these [Hz]")
    p.add_argument("--params", help="ROS 2 parameters YAML applied to the nodes")
    p.add_argument("--out", default="identified.yaml", help="model YAML to write (work files go next to it)")
    p.add_argument("--domain-id", type=int, default=None)
    p.set_defaults(func=cmd_identify)

    p = sub.add_parser("ilc", help="iterative learning feedforward at one frequency, through the graph")
    p.add_argument("--drive", choices=["voltage", "charge", "charge_classic"], default="charge")
    p.add_argument("--freq", type=float, default=75.0)
    p.add_argument("--iterations", type=int, default=15, help="most updates of the table")
    p.add_argument("--final-periods", type=int, default=None, help="periods of the final measurement")
    p.add_argument("--blocks-ahead", type=int, default=16, help="latency: generator blocks ahead of measured")
    p.add_argument("--learning-gain", type=float, default=None)
    common(p)
    p.set_defaults(func=cmd_ilc)
