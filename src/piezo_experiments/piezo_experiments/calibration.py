"""How the simulator was calibrated: the hysteresis (Fig. 4) and the paper scenario (Table 3), offline.

Both run the graph's cores in-process (:mod:`piezo_bringup.offline_chain`: the same blocks, the
same numbers as the graph, a test checks it) and measure with the experiments' own statistics
(:func:`piezo_bringup.analysis.steady_state_stats`).

``piezo-experiment calibrate-hysteresis [--write]``
    Fig. 4 (Sec. 3.3.1): 10 Hz, +-2 um filtered triangle, DC-gain input u = y_d / G(0), loop width
    at zero desired position 8.8 % of the 4 um range with voltage drive (Table 1) and 1.5 % with
    charge drive (Table 2). Both Prandtl-Ishlinskii operators have a fixed, plausible shape (10
    plays, thresholds at the midpoints of [0, 1) x X_ref, geometrically decaying weights w_i ~ q^i)
    and one free parameter, the hysteretic fraction h = sum_i w_i (1 - f_i) (a0 = 1 - h by the
    unity-secant normalisation). 1-D bisections in turn: h_qx (residual H_qx) so that the
    charge-drive width is 1.5 %, then h_vq (H_vq) with that H_qx so that the voltage-drive width is
    8.8 %, repeated until neither moves: the DC-accurate amplifier lets the low-passed H_vq through
    below its crossover (``piezo_model.tube``, (split)), about 10 % of it at 10 Hz, so the charge
    width depends on h_vq as well. Noise-free and deterministic. ``--write`` rewrites
    ``piezo_model/config/hysteresis.yaml``.

``piezo-experiment calibrate-scenario``
    The grid the paper scenario (``config/paper.yaml``) was chosen from: sensor noise, the truth's
    resonance shift and damping against the tables, and the optimal inverse's R. Every grid point
    runs the 44 cells of Table 3 offline and is scored by the fidelity criteria (a)-(f) and the
    number of cells within a factor of 2 of the paper; the ranking is printed, best first.
"""

from __future__ import annotations

import itertools
import json
import math
import time
from pathlib import Path

import numpy as np
from piezo_bringup.analysis import steady_state_stats
from piezo_bringup.graph import default_params_file
from piezo_bringup.offline_chain import node_parameters, simulate
from piezo_model.tube import DEFAULT_LOAD_CAPACITANCE_F, HYSTERESIS_CONFIG

from piezo_experiments import paper
from piezo_experiments.common import DRIVE, FEEDFORWARD, params_path, print_json
from piezo_experiments.runner import RunConfig
from piezo_experiments.table3.fidelity import evaluate_fidelity, format_fidelity

__all__ = ["calibrate_hysteresis", "dc_gain_width", "offline_cell", "register", "scenario_grid"]

N_PLAYS = 10
DECAY = 0.7                        # q of w_i ~ q^i: small thresholds dominate, as in PZT loops
V_REF_V = 133.0                    # +-2 um / G_v(0) x 20 V/V = 133.0 V across the piezo
Q_REF_C = DEFAULT_LOAD_CAPACITANCE_F * V_REF_V   # 2.0e-6 C, also 2 um / T_c(0) for charge drive
TARGET_VOLTAGE_PCT = 8.8
TARGET_CHARGE_PCT = 1.5
MAX_ROUNDS = 8                     # h_qx, h_vq in turn; they settle in a few rounds (H_vq's share is small)


# --------------------------------------------------------------------------------- one cell, offline
def offline_cell(drive: str, feedforward: str, frequency_hz: float, params_files, overrides: dict | None = None,
                 periods: int | None = None) -> dict:
    """One Table 3 cell through the offline chain, measured like a graph run (same window, same statistic)."""
    cfg = RunConfig(drive=drive, feedforward=feedforward, frequency_hz=frequency_hz, periods=periods)
    params = node_parameters([default_params_file(), *params_files], DRIVE[drive], FEEDFORWARD[feedforward],
                             overrides)
    fs = float(params["trajectory_generator"]["sample_rate_hz"])
    period = int(round(fs / frequency_hz))
    params["trajectory_generator"].update(frequency_hz=float(frequency_hz), start_sample=0)
    start = cfg.discard_periods * period
    stop = start + cfg.measured_periods * period
    preview = 0 if feedforward == "dc" else 20000
    s = simulate(params, stop + preview + 4 * int(params["trajectory_generator"]["block_size"]))
    yd, y = s["desired_position"][start:stop], s["measured_position"][start:stop]
    stats = steady_state_stats(yd, y, period, start)
    return {"rms_error_percent": float(stats.rms_error_percent),
            "hysteresis_width_percent": float(stats.hysteresis_width_percent),
            "peak_input_v": float(np.max(np.abs(s["amplifier_input"][start:stop])))}


# --------------------------------------------------------------------------------- hysteresis
def pi_section(h: float, reference_amplitude: float, unit: str) -> dict:
    """PI parameters of the fixed shape with hysteretic fraction h, already normalised."""
    f = (np.arange(N_PLAYS) + 0.5) / N_PLAYS
    shape = DECAY ** np.arange(N_PLAYS)
    w = h * shape / np.sum(shape * (1 - f))
    return {"reference_amplitude": reference_amplitude, "unit": unit, "thresholds": [round(float(x), 6) for x in f],
            "weights": [float(x) for x in w], "linear_weight": float(1.0 - h)}


def hysteresis_config(h_vq: float, h_qx: float) -> dict:
    return {"load_capacitance_f": DEFAULT_LOAD_CAPACITANCE_F,
            "voltage_to_charge": pi_section(h_vq, V_REF_V, "V"),
            "charge_to_position": pi_section(h_qx, Q_REF_C, "C")}


def dc_gain_width(drive: str, config_file: Path | None, hysteresis_enabled: bool = True) -> dict:
    """Width and rms error of the noise-free 10 Hz DC-gain run (Fig. 4) with a hysteresis file."""
    tube = {"sensor_noise_rms": 0.0, "adc_bits": 0, "hysteresis_enabled": hysteresis_enabled,
            "truth_resonance_shift": 0.0, "truth_damping_scale": 1.0, "truth_gain_error": 0.0,
            "hysteresis_file": str(config_file) if config_file else ""}
    return offline_cell(drive, "dc", 10.0, [], {"tube_sim": tube}, periods=3)


def bisect(fn, target: float, lo: float, hi: float, tol: float = 1e-4) -> float:
    """Find h in [lo, hi] with fn(h) = target (fn increasing), to |fn - target| < tol %."""
    f_lo, f_hi = fn(lo) - target, fn(hi) - target
    if f_lo > 0 or f_hi < 0:
        raise RuntimeError(f"target {target} not bracketed: {f_lo + target:.3f} .. {f_hi + target:.3f}")
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        f_mid = fn(mid) - target
        if abs(f_mid) < tol:
            return mid
        lo, hi = (mid, hi) if f_mid < 0 else (lo, mid)
    return 0.5 * (lo + hi)


def yaml_text(cfg: dict, widths: dict) -> str:
    def section(name: str, s: dict, comment: str) -> str:
        lines = [f"{name}:  # {comment}",
                 f"  reference_amplitude: {s['reference_amplitude']!r}  # X_ref [{s['unit']}]: full-range amplitude",
                 f"  unit: {s['unit']}",
                 "  # f_i: thresholds as fractions of X_ref (r_i = f_i * X_ref), uniform midpoints of [0, 1)",
                 f"  thresholds: [{', '.join(repr(x) for x in s['thresholds'])}]",
                 f"  # w_i: geometric, ratio {DECAY}; normalised so a0 + sum w_i (1 - f_i) = 1 (unity secant gain)",
                 "  weights: [" + ", ".join(f"{x:.10g}" for x in s["weights"]) + "]",
                 f"  linear_weight: {s['linear_weight']:.10g}  # a0 = 1 - h"]
        return "\n".join(lines)

    return "\n".join([
        "# Prandtl-Ishlinskii hysteresis of the simulated tube (piezo_model.hysteresis, .tube).",
        "# Generated by `piezo-experiment calibrate-hysteresis --write`; do not edit by hand.",
        "# Calibrated to paper Fig. 4 (10 Hz, +-2 um filtered triangle, DC-gain input, fs = 63 kHz):",
        f"#   voltage drive (Table 1): width {widths['voltage']:.3f} % of 4 um (paper 8.8 %)",
        f"#   charge drive  (Table 2): width {widths['charge']:.3f} % of 4 um (paper 1.5 %)",
        f"#   linear dynamics alone:   {widths['voltage_linear']:.3f} % (voltage), "
        f"{widths['charge_linear']:.3f} % (charge)",
        "# Chain: voltage v -> H_vq -> q = C_L v_q -> H_qx -> q_x / C_L -> T_v(s);  charge q -> H_qx -> T_c(s),",
        "# DC-accurate charge q -> q + LP_c[C_L H_vq[q / C_L] - q] -> H_qx -> T_c(s), f_c = 1/(2 pi R_L C_L).",
        f"load_capacitance_f: {cfg['load_capacitance_f']!r}  # C_L [F]; converts volts to the charge H_qx acts on",
        section("voltage_to_charge", cfg["voltage_to_charge"],
                "H_vq, dominant voltage-to-charge hysteresis (charge drive: only below f_c)"),
        section("charge_to_position", cfg["charge_to_position"],
                "H_qx, residual charge-to-strain hysteresis (both drives)"),
        ""])


def calibrate_hysteresis(work: Path) -> tuple[dict, dict]:
    """The two bisections; returns (config, widths)."""
    work.mkdir(parents=True, exist_ok=True)

    def width(drive, h_vq, h_qx):
        path = work / "trial.yaml"
        path.write_text(yaml_text(hysteresis_config(h_vq, h_qx), {"voltage": 0, "charge": 0, "voltage_linear": 0,
                                                                 "charge_linear": 0}))
        return dc_gain_width(drive, path)["hysteresis_width_percent"]

    lin_v = dc_gain_width("voltage", None, hysteresis_enabled=False)["hysteresis_width_percent"]
    lin_c = dc_gain_width("charge", None, hysteresis_enabled=False)["hysteresis_width_percent"]
    h_vq = 0.0
    for _ in range(MAX_ROUNDS):
        h_qx = bisect(lambda h, h_vq=h_vq: width("charge", h_vq, h), TARGET_CHARGE_PCT, 0.0, 0.5)
        h_vq_new = bisect(lambda h, h_qx=h_qx: width("voltage", h, h_qx), TARGET_VOLTAGE_PCT, 0.0, 0.99)
        settled = abs(h_vq_new - h_vq) < 1e-6
        h_vq = h_vq_new
        if settled:
            break
    cfg = hysteresis_config(h_vq, h_qx)
    widths = {"voltage": width("voltage", h_vq, h_qx), "charge": width("charge", h_vq, h_qx),
              "voltage_linear": lin_v, "charge_linear": lin_c, "h_vq": h_vq, "h_qx": h_qx}
    return cfg, widths


def cmd_calibrate_hysteresis(args) -> int:
    out = Path(args.out)
    shipped = {d: dc_gain_width(d, None) for d in ("voltage", "charge")}
    print(f"shipped {HYSTERESIS_CONFIG}: width voltage {shipped['voltage']['hysteresis_width_percent']:.3f} %, "
          f"charge {shipped['charge']['hysteresis_width_percent']:.3f} % (targets 8.8 / 1.5)", flush=True)
    cfg, widths = calibrate_hysteresis(out / "calibrate_hysteresis")
    print(f"h_vq = {widths['h_vq']:.6f}   h_qx = {widths['h_qx']:.6f}")
    print(f"linear only : voltage {widths['voltage_linear']:.3f} %   charge {widths['charge_linear']:.3f} %")
    print(f"width       : voltage {widths['voltage']:.3f} % (target 8.8)   "
          f"charge {widths['charge']:.3f} % (target 1.5)")
    if args.write:
        Path(str(HYSTERESIS_CONFIG)).write_text(yaml_text(cfg, widths))
        print(f"wrote {HYSTERESIS_CONFIG}")
    print_json({"calibrated": widths, "shipped": {d: r["hysteresis_width_percent"] for d, r in shipped.items()},
                "written": bool(args.write)})
    return 0


# --------------------------------------------------------------------------------- scenario
def scenario_grid(params_files, noise, shifts, dampings, weights, freqs=paper.FREQUENCIES_HZ, progress=None) -> list:
    """Score every grid point by the fidelity criteria and the cells within a factor of 2 (offline, 44 cells each)."""
    rows = []
    for noise_rms, shift, damping, r in itertools.product(noise, shifts, dampings, weights):
        tube = {"sensor_noise_rms": noise_rms, "truth_resonance_shift": shift, "truth_damping_scale": damping}
        ff = {"input_weight_r": r}
        table, hyst = {}, {}
        for f in freqs:
            for key, (drive, method) in paper.METHODS.items():
                res = offline_cell(drive, method, float(f), params_files, {"tube_sim": tube, "feedforward": ff})
                table.setdefault(f, {})[key] = res["rms_error_percent"]
                if f == 10 and method == "dc":
                    hyst[drive] = res["hysteresis_width_percent"]
        fid = evaluate_fidelity(table, hyst)
        within = sum(1 for f in freqs for k, theirs in zip(paper.METHODS, paper.TABLE3[f])
                     if 0.5 <= table[f][k] / theirs <= 2.0)
        row = {"sensor_noise_rms": noise_rms, "truth_resonance_shift": shift, "truth_damping_scale": damping,
               "input_weight_r": r, "criteria_passed": fid["passed"], "cells_within_2x": within,
               "table": {f"{f:g}": table[f] for f in freqs}, "hysteresis_10hz_percent": hyst,
               "fidelity": format_fidelity(fid)}
        rows.append(row)
        if progress:
            progress(row)
    rows.sort(key=lambda r: (-r["criteria_passed"], -r["cells_within_2x"]))
    return rows


def _floats(text: str) -> list[float]:
    return [float(x) for x in text.split(",") if x.strip()]


def cmd_calibrate_scenario(args) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    params = params_path(args.params or "paper.yaml")
    freqs = tuple(args.freqs) if args.freqs else paper.FREQUENCIES_HZ
    t0 = time.monotonic()
    n = math.prod(len(_floats(x)) for x in (args.noise, args.shift, args.damping, args.weight))

    def progress(row):
        print(f"  noise {row['sensor_noise_rms']:g} um, shift {row['truth_resonance_shift']:+g}, damping "
              f"x{row['truth_damping_scale']:g}, R {row['input_weight_r']:g}: {row['criteria_passed']}/6 criteria, "
              f"{row['cells_within_2x']}/{4 * len(freqs)} cells within 2x ({time.monotonic() - t0:.0f} s)", flush=True)

    print(f"calibrate-scenario: {n} grid points x {4 * len(freqs)} cells, offline, on {params[0].name}", flush=True)
    rows = scenario_grid(params, _floats(args.noise), _floats(args.shift), _floats(args.damping),
                         _floats(args.weight), freqs, progress)
    (out / "calibrate_scenario.json").write_text(json.dumps(rows, indent=1))
    best = rows[0]
    print("best:", {k: best[k] for k in ("sensor_noise_rms", "truth_resonance_shift", "truth_damping_scale",
                                          "input_weight_r", "criteria_passed", "cells_within_2x")})
    print_json({"best": {k: v for k, v in best.items() if k != "fidelity"}, "grid_points": len(rows),
                "runtime_s": round(time.monotonic() - t0, 1), "out": str(out / "calibrate_scenario.json")})
    return 0


def register(sub) -> None:
    p = sub.add_parser("calibrate-hysteresis", help="calibrate the PI hysteresis to Fig. 4 (offline)")
    p.add_argument("--write", action="store_true", help="rewrite piezo_model/config/hysteresis.yaml")
    p.add_argument("--out", default="out", help="work directory")
    p.set_defaults(func=cmd_calibrate_hysteresis)

    p = sub.add_parser("calibrate-scenario", help="the grid the paper scenario was chosen from (offline, slow)")
    p.add_argument("--params", help="scenario file the grid varies (default paper.yaml)")
    p.add_argument("--noise", default="0.02,0.03", help="sensor_noise_rms values [um], comma separated")
    p.add_argument("--shift", default="0,-0.01", help="truth_resonance_shift values")
    p.add_argument("--damping", default="1.0,1.3", help="truth_damping_scale values")
    p.add_argument("--weight", default="3e-5,1e-4", help="input_weight_r values [(um/V)^2] (r_corner_hz from --params)")
    p.add_argument("--freqs", type=float, nargs="+", help="subset of frequencies [Hz]")
    p.add_argument("--out", default="out", help="output directory")
    p.set_defaults(func=cmd_calibrate_scenario)
