"""``piezo-experiment identify``: a rational model (eq. 9) identified through the topics, written as a model YAML.

Excites the plant through the graph with the small-signal periodic multisine (or chirp) of
``piezo-experiment frf`` (:func:`piezo_experiments.characterise.design_excitation`: its level keeps
the drive within ``--level`` of the amplifier's voltage and slew limits, the output within the
ADC range and |u| <= 10 V), estimates the FRF amplifier_input -> measured_position with coherence
(:func:`piezo_experiments.frf.periodic_frf`), removes the sampling and fits a continuous rational
model of ``--zeros``/``--poles`` (default 4 / 6, eq. 9) (:mod:`piezo_experiments.identify`). The
model YAML (``--out FILE.yaml``) is a continuous zpk in rad/s like Tables 1-2, loadable by the
feedforward node (``model_file:=FILE.yaml``); its ``amplifier`` section is the shipped table's
(gain, drive unit) with the identified poles nearest the shipped amplifier poles named as the
amplifier's.

``--truth-resonance-shift`` / ``--truth-damping-scale`` set the simulator's truth (tube_sim
parameters, on top of ``--params``) and make the command report the identified lightly damped
poles and zeros against the truth's; ``--validate-freqs`` then also runs the optimal-inverse
feedforward with the identified model and with the true model (same weights) at those frequencies
and reports the ratio of their rms errors.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
from piezo_bringup.analysis import complete_windows, load_run
from piezo_bringup.graph_run import GraphSession

from piezo_experiments import characterise as ec
from piezo_experiments import frf as frfmod
from piezo_experiments.common import DRIVE, DRIVE_CHOICES, add_common, node_params, print_json, run_params
from piezo_experiments.identify import fit_error, fit_measured, match_roots, model_from_fit, root_table
from piezo_experiments.runner import RunConfig, run_experiment

__all__ = ["cmd_identify", "register"]


def cmd_identify(args) -> int:
    """Set up the excitation, run it through the graph, fit the model, compare it with the truth, report."""
    t0 = time.monotonic()
    setup = _set_up(args)
    session = GraphSession(args.domain_id, args.namespace)
    try:
        run = run_experiment(setup["cfg"], session, namespace=args.namespace, log_dir=setup["work"] / "logs")
        model, est, u, d = _fit(args, setup, run)
        result = _report_fit(args, setup, model, est, u, d, run)
        if args.truth_resonance_shift is not None or args.truth_damping_scale is not None:
            result["truth"], truth_file = _against_truth(args, setup, model)
            if args.validate_freqs:
                result["validation"] = _validate(args, session, setup["params"], setup["tube"], model,
                                                 setup["out_yaml"], truth_file, setup["work"])
    finally:
        session.close()
    _write_result(result, setup, t0)
    return 0


def _set_up(args) -> dict:
    """Paths, the excitation (saved as the generator's waveform file) and the run's configuration."""
    out_yaml = Path(args.out)
    if out_yaml.suffix not in (".yaml", ".yml"):
        raise SystemExit("--out must name a .yaml model file")
    work = out_yaml.resolve().parent / (out_yaml.stem + "_work")
    work.mkdir(parents=True, exist_ok=True)
    params = run_params(args)
    fs = float(node_params("trajectory_generator", params)["sample_rate_hz"])
    p = int(round(args.period_s * fs))
    exc = ec.design_excitation(args.drive, params, p, args.f_min, args.f_max, args.lines, args.excitation, args.seed,
                               args.level)
    wave = work / f"excitation_{args.drive}.npy"
    np.save(wave, exc["y_d"])
    print(ec.describe_excitation(exc, args.excitation, fs, p), flush=True)
    tube = {"hysteresis_enabled": bool(args.hysteresis)}
    if args.truth_resonance_shift is not None:
        tube["truth_resonance_shift"] = float(args.truth_resonance_shift)
    if args.truth_damping_scale is not None:
        tube["truth_damping_scale"] = float(args.truth_damping_scale)
    cfg = RunConfig(drive=args.drive, feedforward="dc", frequency_hz=fs / p, periods=args.periods, settle_s=0.0,
                    trajectory={"trajectory": "file", "waveform_file": str(wave)}, overrides={"tube_sim": tube},
                    params_files=params, bag_dir=work / f"bag_identify_{args.drive}", hardware=args.hardware,
                    timeout_s=max(120.0, 30.0 * (args.periods + 2) * p / fs))
    return {"out_yaml": out_yaml, "work": work, "params": params, "fs": fs, "p": p, "exc": exc, "tube": tube,
            "cfg": cfg}


def _fit(args, setup: dict, run: dict):
    """The measured FRF of the run's window and the rational model fitted to it (saved as the model YAML)."""
    p, fs, cfg = setup["p"], setup["fs"], setup["cfg"]
    s = load_run(run["bag"], ["desired_position", "amplifier_input", "drive", "measured_position"])
    start = s["desired_position"].first_sample + cfg.discard_periods * p
    stop = start + args.periods * p
    w = complete_windows(s, start, stop)   # LostSamples (how many, where) if the run lost any
    u, y = w["amplifier_input"], w["measured_position"]
    d = w.get("drive", np.full(len(u), np.nan))
    est = frfmod.periodic_frf(u, y, p, setup["exc"]["bins"], fs)
    reference = ec.model_for(args.drive)
    fit, _, _ = fit_measured(est, reference, fs, args.zeros, args.poles)
    model = model_from_fit(fit, reference, setup["out_yaml"].stem)
    model.save(setup["out_yaml"])
    return model, est, u, d


def _report_fit(args, setup: dict, model, est, u, d, run: dict) -> dict:
    """Print the identified model and its fit error; the result's keys so far."""
    # Fit error against the measurement itself (sampled model vs sampled data).
    err_meas = fit_error(est.f_hz, est.h, model.zoh_frequency_response(est.f_hz, setup["fs"]))
    print(f"recorded: peak input {np.max(np.abs(u)):.3f} V, peak drive {np.nanmax(np.abs(d)):.4g} "
          f"{setup['exc']['drive_unit']}, min coherence {np.min(est.coherence):.5f}", flush=True)
    print(root_table(model, f"Identified model ({args.drive} drive, {args.zeros} zeros, {args.poles} poles), "
                            f"eq. 9:"))
    print(f"fit error (ZOH of the fit vs the measured FRF, {est.f_hz[0]:g}-{est.f_hz[-1]:g} Hz): max "
          f"{err_meas['max_mag_error_db']:.3f} dB, {err_meas['max_phase_error_deg']:.3f} deg (rms "
          f"{err_meas['rms_mag_error_db']:.3f} dB, {err_meas['rms_phase_error_deg']:.3f} deg)")
    return {"drive": args.drive, "drive_mode": DRIVE[args.drive], "n_zeros": args.zeros, "n_poles": args.poles,
            "gain": model.gain, "zeros_rad_s": [[z.real, z.imag] for z in model.zeros],
            "poles_rad_s": [[q.real, q.imag] for q in model.poles], **err_meas,
            "min_coherence": float(np.min(est.coherence)), "lines": len(est.f_hz),
            "peak_input_v": float(np.max(np.abs(u))),
            "peak_drive": float(np.nanmax(np.abs(d))) if np.any(np.isfinite(d)) else None,
            "bag": run["bag"]}


def _against_truth(args, setup: dict, model) -> tuple[dict, Path]:
    """The identified poles and zeros against the simulator's truth (printed); the truth's model file."""
    tube_params = node_params("tube_sim", setup["params"], setup["tube"])
    shift = float(tube_params["truth_resonance_shift"])
    damp = float(tube_params["truth_damping_scale"])
    gerr = float(tube_params["truth_gain_error"])
    truth = ec.model_for(args.drive).perturbed(resonance_shift=shift, damping_scale=damp, gain_error=gerr)
    truth = dataclasses.replace(truth, name=f"truth_{args.drive}")
    truth_file = setup["work"] / f"truth_{args.drive}.yaml"
    truth.save(truth_file)
    rows = [dict(kind="zero", **r) for r in match_roots(model.zeros, truth.zeros)] + \
           [dict(kind="pole", **r) for r in match_roots(model.poles, truth.poles)]
    print(f"against the truth (resonance shift {shift:+g}, damping x{damp:g}):")
    print(f"  {'':5} {'truth Hz':>10} {'ident. Hz':>10} {'err %':>7} {'truth zeta':>11} {'ident. zeta':>11} "
          f"{'err %':>7}")
    for r in rows:
        print(f"  {r['kind']:5} {r['truth_hz']:10.2f} {r['identified_hz']:10.2f} "
              f"{100 * r['frequency_error']:7.3f} {r['truth_zeta']:11.5f} {r['identified_zeta']:11.5f} "
              f"{100 * r['damping_error']:7.2f}")
    return {"resonance_shift": shift, "damping_scale": damp, "model_file": str(truth_file),
            "roots": rows,
            "max_frequency_error": max(abs(r["frequency_error"]) for r in rows),
            "max_damping_error": max(abs(r["damping_error"]) for r in rows),
            "within_2pct_frequency_20pct_damping": all(
                abs(r["frequency_error"]) <= 0.02 and abs(r["damping_error"]) <= 0.2 for r in rows)}, truth_file


def _write_result(result: dict, setup: dict, t0: float) -> None:
    """identify.json in the work directory, and the JSON line (the three headline keys last)."""
    result["model_file"] = str(setup["out_yaml"])
    result["total_time_s"] = round(time.monotonic() - t0, 1)
    (setup["work"] / "identify.json").write_text(json.dumps(result, indent=2))
    tail = {"max_mag_error_db": result["max_mag_error_db"], "max_phase_error_deg": result["max_phase_error_deg"],
            "model_file": str(setup["out_yaml"])}
    full = dict(result)
    for k in tail:
        full.pop(k)
    full.update(tail)   # the three keys the issue asks for, last
    print_json(full)


def _validate(args, session, params, tube, model, out_yaml, truth_file, work) -> list[dict]:
    """Optimal-inverse feedforward with the identified and with the true model, same weights, same truth."""
    rows = []
    tube_v = dict(tube)   # the same tube as identified: truth and hysteresis setting (off unless --hysteresis)
    for f in args.validate_freqs:
        r = {}
        for which, mf in (("identified", out_yaml.resolve()), ("true", truth_file)):
            cfg = RunConfig(drive=args.drive, feedforward="optimal", frequency_hz=float(f), params_files=params,
                            overrides={"feedforward": {"model_file": str(mf)}, "tube_sim": tube_v},
                            bag_dir=work / f"bag_ff_{which}_{f:g}Hz", hardware=args.hardware)
            res = run_experiment(cfg, session, namespace=args.namespace, log_dir=work / "logs")
            r[which] = res["rms_error_percent"]
        r["frequency_hz"] = float(f)
        r["ratio"] = r["identified"] / r["true"]
        r["within_10pct"] = abs(r["ratio"] - 1) <= 0.10
        print(f"  feedforward at {f:g} Hz: rms {r['identified']:.3f} % with the identified model, {r['true']:.3f} % "
              f"with the true model (ratio {r['ratio']:.3f})", file=sys.stdout, flush=True)
        rows.append(r)
    return rows


def register(sub) -> None:
    p = sub.add_parser("identify", help="identify a rational model (eq. 9) through the topics; write its YAML")
    p.add_argument("--drive", choices=DRIVE_CHOICES, default="voltage")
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
    add_common(p)
    p.set_defaults(out="identified.yaml", func=cmd_identify)
