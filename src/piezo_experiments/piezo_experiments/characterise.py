"""``piezo-experiment frf`` and ``piezo-experiment hysteresis``: the paper's Fig. 2 and Fig. 4.

Both run the real node graph (:func:`piezo_experiments.runner.run_experiment`), record a bag
and compute everything from it. ``--drive charge`` is the DC-accurate charge amplifier
(``common.DRIVE``). The last printed line is the JSON result.

frf (Fig. 2, Tables 1-2)
------------------------
- Excitation: a periodic multisine, 0.5 s period (2 Hz grid), ~100 log-spaced lines from
  10 Hz to 5 kHz, written as one period to an ``.npy`` file and played by the generator's
  ``file`` trajectory; ``--excitation chirp`` uses a periodic log chirp over the same band
  instead (evaluated at the same lines; at the same limits it puts little energy near 5 kHz,
  coherence there drops to ~0.3 and the magnitude error to several dB: a cross-check only).
  The feedforward is ``dc_gain`` (u = y_d / G(0)), so ``amplifier_input`` is the
  scaled excitation. Line amplitudes are raised where the model is small
  (``sqrt(G(0) / |G(f)|)``, clipped to 0.25..4, as a DSA's auto-level would), and the level is
  chosen from an offline prediction with the amplifier emulator and the ZOH model so that the
  drive stays within half the amplifier limits (300 V, slew I/C_L = 6.7 V/us), the output
  within half the ADC range and |u| <= 10 V. Predicted and recorded peaks are printed.
- Run: ``discard_periods`` = 2 whole periods (the runner's minimum; 1 s against the 31 ms
  settling of the 212 Hz mode), then ``--periods`` (8) periods are analysed.
- Linear dynamics as the paper's DSA measured them: by default the tube_sim's hysteresis is
  disabled (``--hysteresis`` keeps it on, and the result is reported the same way); the default
  sensor noise (0.02 um rms) stays on.
- Estimate: per line, from the FFT of each whole period of the recorded ``amplifier_input``
  (u) and ``measured_position`` (y), H1 = sum Y conj(U) / sum |U|^2 across periods, with the
  coherence across periods (:func:`piezo_bringup.frf.periodic_frf`); never from the desired
  position.
- Reference: the ZOH-discretised model (``PlantModel.zoh_frequency_response`` at 63 kHz,
  Table 1 for voltage, Table 2 for charge): the sampled system is that, the DAQ's hold adding
  a half-sample delay (14 deg at 5 kHz) that belongs to the DAQ. ``max_mag_error_db`` /
  ``max_phase_error_deg`` are against it; ``*_continuous`` keys against the continuous model
  G(j w); ``*_split_zoh`` keys against ZOH(amplifier part) x ZOH(tube part), which is how
  the simulator discretises the chain (the amplifier node and tube_sim each hold their input),
  so those keys check the measurement itself. ``bounds_hold_up_to_hz`` is the highest line up
  to which every line is within 1 dB / 5 deg of the ZOH reference.
- Known result (measured, both drives): against ZOH(G) the bounds hold only up to ~2 kHz;
  at 5 kHz the measured response is ~17 deg late and ~1 dB off, while against
  ZOH(amplifier) x ZOH(tube) it is within 0.1 dB / 0.5 deg everywhere. The simulator holds
  twice (the amplifier's output samples are held again by the tube's ZOH discretisation),
  and ZOH(A) ZOH(T) != ZOH(A T): the second hold adds about another half sample of delay
  (-16.5 deg at 5 kHz, 2 deg at 1 kHz) plus a magnitude change near the 4.9 kHz amplifier
  pole. That is a property of the simulator, not of the estimate; the fix belongs in the
  amplifier / tube_sim discretisation, not here.
- Outputs: ``OUT/frf_<drive>.csv`` (f_hz, measured magnitude/phase, model magnitude/phase,
  coherence, ...), ``OUT/frf_<drive>.png`` (Bode plot like Fig. 2: measured dots, model
  line, log frequency axis, dB, degrees), ``OUT/frf_<drive>.json``.

hysteresis (Fig. 4)
-------------------
The DC-gain filtered +-2 um triangle at ``--freq`` (10 Hz) in the default scenario
(hysteresis on, noise on). The width is the runner's (``tracking.tracking_stats``: the output
deviation between falling and rising branches at zero desired position). The loop of the
analysed periods, desired (input, um) versus measured (output, um) with equal axes and
arrows at zero input, goes to ``OUT/hysteresis_<drive>_<f>Hz.png``, the series to a CSV.
60 periods are analysed by default (after the runner's 3 discarded): the width is a difference
of output values interpolated at the zero crossings, and with 0.02 um rms sensor noise one
period's crossings scatter it by ~0.6 % of range (0.37 % rms over 3 periods, 0.1 % over 40),
comparable to the whole charge-drive width of 1.5 %. The plot shows every analysed period
(grey) and their period average (black), like the single clean loop of Fig. 4.
"""

from __future__ import annotations

import csv
import json
import time
from pathlib import Path

import matplotlib
import numpy as np
import scipy.signal
from piezo_bringup.analysis import complete_windows, load_run
from piezo_bringup.graph_run import GraphSession
from piezo_bringup.tracking import branch_crossings, crossing_fit_half_width
from piezo_feedforward.trajectories import Chirp, whole_sample_repeat
from piezo_model.builders.amplifier import amplifier_from_params
from piezo_model.drives import model_for_drive
from piezo_model.lti import load_model

from piezo_experiments import frf as frfmod
from piezo_experiments import paper
from piezo_experiments.common import DRIVE, DRIVE_CHOICES, add_common, node_params, print_json, run_params
from piezo_experiments.runner import RunConfig, run_experiment

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402 - after the backend is chosen

__all__ = ["register", "cmd_frf", "cmd_hysteresis", "design_excitation"]

MAG_BOUND_DB = 1.0
PHASE_BOUND_DEG = 5.0
DAQ_LIMIT_V = 10.0


def model_for(drive: str):
    """The shipped model measured with the drive of ``piezo-experiment --drive``."""
    return load_model(model_for_drive(DRIVE[drive]))


def design_excitation(drive: str, params_files, period_samples: int, f_min_hz: float, f_max_hz: float,
                      n_lines: int, kind: str = "multisine", seed: int = 0, level: float = 0.5) -> dict:
    """One period of the amplifier input u [V] and the desired position y_d = G(0) u [um].

    The scale is the largest for which the predicted drive stays within ``level`` of the
    amplifier's voltage and slew limits (the amplifier as ``params_files`` configure it), the
    predicted output within ``level`` of the ADC range, and |u| <= 10 V (DAQ). Returns the tables,
    the bins and the predicted peaks.
    """
    amp_params = node_params("amplifier", params_files, {"drive_mode": DRIVE[drive]})
    fs = float(amp_params["sample_rate_hz"])
    adc_full_scale_um = float(node_params("tube_sim", params_files)["adc_full_scale_um"])
    model = model_for(drive)
    p = int(period_samples)
    if kind == "multisine":
        bins = frfmod.log_spaced_bins(f_min_hz, f_max_hz, n_lines, p, fs)
        f = bins * fs / p
        weight = np.clip(np.sqrt(abs(model.dc_gain()) / np.abs(model.zoh_frequency_response(f, fs))), 0.25, 4.0)
        table = frfmod.multisine_table(p, bins, weight, seed=seed)
    elif kind == "chirp":
        table = Chirp(f_min_hz, f_max_hz, p / fs, amplitude_um=1.0, sample_rate_hz=fs).one_period()
        table = table - table.mean()
        table /= np.max(np.abs(table))
        bins = frfmod.log_spaced_bins(f_min_hz, f_max_hz, n_lines, p, fs)
    else:
        raise ValueError(f"excitation must be multisine or chirp, got {kind!r}")
    # Offline prediction for unit scale (linear, so peaks scale with the amplitude).
    amp = amplifier_from_params(amp_params)
    small = 1e-3  # [V]: far inside every limit, so the emulator is linear
    d = amp.process(small * np.tile(table, 3))[0][-p:] / small
    y = scipy.signal.sosfilt(model.sos(fs), np.tile(table, 3))[-p:]
    drive_peak, drive_step, y_peak = np.max(np.abs(d)), np.max(np.abs(np.diff(d))), np.max(np.abs(y))
    scale = min(DAQ_LIMIT_V, level * amp.output_limit / drive_peak, level * amp.slew_limit_per_sample / drive_step,
                level * adc_full_scale_um / y_peak)
    u = scale * table
    return {"u": u, "y_d": model.dc_gain() * u, "bins": bins, "scale_v": float(scale),
            "crest_factor": frfmod.crest_factor(table),
            "predicted_peak_input_v": float(np.max(np.abs(u))), "predicted_peak_drive": float(scale * drive_peak),
            "predicted_max_slew_per_s": float(scale * drive_step * fs),
            "predicted_peak_output_um": float(scale * y_peak),
            "drive_limit": float(amp.output_limit), "slew_limit_per_s": float(amp.slew_limit_per_sample * fs),
            "drive_unit": amp.output_unit}


# --------------------------------------------------------------------------------------- frf
def cmd_frf(args) -> int:
    """Set up the excitation, run it through the graph, estimate the FRF, compare it with the model, report."""
    t_start = time.monotonic()
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    params, fs, p, exc, cfg = _frf_set_up(args, out)
    with GraphSession(args.domain_id, args.namespace) as session:
        run = run_experiment(cfg, session, namespace=args.namespace, log_dir=out / "logs")
    s = load_run(run["bag"], ["desired_position", "amplifier_input", "drive", "measured_position"])
    start = s["desired_position"].first_sample + cfg.discard_periods * p
    stop = start + args.periods * p
    w = complete_windows(s, start, stop)   # LostSamples (how many, where) if the run lost any
    u, y, d = w["amplifier_input"], w["measured_position"], w.get("drive")
    est = frfmod.periodic_frf(u, y, p, exc["bins"], fs)
    model = model_for(args.drive)
    cmp = _frf_compare(est, model, fs, args)
    result = _frf_report(args, out, est, model, cmp, u, y, d, exc, fs, p, params, cfg, run, t_start)
    (out / f"{_frf_stem(args)}.json").write_text(json.dumps(result, indent=2))
    print_json(result)
    return 0


def _frf_set_up(args, out: Path):
    """The excitation (saved as the generator's waveform file) and the run's configuration."""
    params = run_params(args)
    fs = float(node_params("trajectory_generator", params)["sample_rate_hz"])
    p = int(round(args.period_s * fs))
    exc = design_excitation(args.drive, params, p, args.f_min, args.f_max, args.lines, args.excitation, args.seed,
                            args.level)
    wave = out / f"excitation_{args.drive}.npy"
    np.save(wave, exc["y_d"])
    print(describe_excitation(exc, args.excitation, fs, p), flush=True)
    f0 = fs / p
    cfg = RunConfig(drive=args.drive, feedforward="dc", frequency_hz=f0, periods=args.periods, settle_s=0.0,
                    trajectory={"trajectory": "file", "waveform_file": str(wave)},
                    overrides={"tube_sim": {"hysteresis_enabled": bool(args.hysteresis)}},
                    params_files=params, bag_dir=out / f"bag_frf_{args.drive}", hardware=args.hardware,
                    timeout_s=max(120.0, 30.0 * (args.periods + 2) * p / fs))
    return params, fs, p, exc, cfg


def _frf_compare(est, model, fs: float, args) -> dict:
    """The measured FRF against the ZOH model, the continuous model and ZOH(amplifier) x ZOH(tube)."""
    amp_part, tube_part = model.split()
    h_zoh = model.zoh_frequency_response(est.f_hz, fs)
    h_cont = model.frequency_response(est.f_hz)
    h_split = amp_part.zoh_frequency_response(est.f_hz, fs) * tube_part.zoh_frequency_response(est.f_hz, fs)
    band = (args.f_min, args.f_max)
    return {"h_zoh": h_zoh, "h_cont": h_cont,
            "zoh": frfmod.compare(est.f_hz, est.h, h_zoh, *band),
            "cont": frfmod.compare(est.f_hz, est.h, h_cont, *band),
            "split": frfmod.compare(est.f_hz, est.h, h_split, *band),
            "up_to": frfmod.passing_band(est.f_hz, est.h, h_zoh, MAG_BOUND_DB, PHASE_BOUND_DEG)}


def _frf_stem(args) -> str:
    return (f"frf_{args.drive}" + ("_hysteresis" if args.hysteresis else "")
            + ("_chirp" if args.excitation == "chirp" else ""))


def _frf_report(args, out: Path, est, model, cmp: dict, u, y, d, exc: dict, fs: float, p: int, params, cfg,
                run: dict, t_start: float) -> dict:
    """Print the comparison, write the CSV and the Bode plot; the result dict."""
    c_zoh, c_cont, c_split, up_to = cmp["zoh"], cmp["cont"], cmp["split"], cmp["up_to"]
    peak_u = float(np.max(np.abs(u)))
    peak_d = float(np.max(np.abs(d))) if d is not None else None
    slew = float(np.max(np.abs(np.diff(d))) * fs) if d is not None else None
    drive_text = (f"peak drive {peak_d:.4g} {exc['drive_unit']} (limit {exc['drive_limit']:.4g}), max slew "
                  f"{slew:.4g} {exc['drive_unit']}/s (limit {exc['slew_limit_per_s']:.4g})" if d is not None
                  else "no drive topic (external hardware)")
    print(f"recorded: peak input {peak_u:.3f} V, {drive_text}, peak output {np.max(np.abs(y)):.3f} um", flush=True)
    print(f"vs ZOH model: max |mag err| {c_zoh['max_mag_error_db']:.3f} dB at {c_zoh['worst_mag_f_hz']:g} Hz, "
          f"max |phase err| {c_zoh['max_phase_error_deg']:.2f} deg at {c_zoh['worst_phase_f_hz']:g} Hz; "
          f"within {MAG_BOUND_DB:g} dB / {PHASE_BOUND_DEG:g} deg up to {up_to} Hz", flush=True)
    print(f"vs continuous model: {c_cont['max_mag_error_db']:.3f} dB, {c_cont['max_phase_error_deg']:.2f} deg; "
          f"vs ZOH(amplifier) x ZOH(tube): {c_split['max_mag_error_db']:.3f} dB, "
          f"{c_split['max_phase_error_deg']:.2f} deg; min coherence {np.min(est.coherence):.5f}", flush=True)
    stem = _frf_stem(args)
    csv_path = out / f"{stem}.csv"
    _write_frf_csv(csv_path, est, cmp["h_zoh"], cmp["h_cont"])
    png_path = out / f"{stem}.png"
    _bode_png(png_path, est, model, fs, args)
    return {
        "drive": args.drive, "drive_mode": DRIVE[args.drive], "model": model.name, "reference": "zoh",
        "excitation": args.excitation, "hysteresis_enabled": bool(args.hysteresis),
        "max_mag_error_db": c_zoh["max_mag_error_db"], "max_phase_error_deg": c_zoh["max_phase_error_deg"],
        "f_min_hz": c_zoh["f_min_hz"], "f_max_hz": c_zoh["f_max_hz"], "n_lines": c_zoh["n_lines"],
        "worst_mag_f_hz": c_zoh["worst_mag_f_hz"], "worst_phase_f_hz": c_zoh["worst_phase_f_hz"],
        "rms_mag_error_db": c_zoh["rms_mag_error_db"], "rms_phase_error_deg": c_zoh["rms_phase_error_deg"],
        "within_bounds": bool(c_zoh["max_mag_error_db"] <= MAG_BOUND_DB
                              and c_zoh["max_phase_error_deg"] <= PHASE_BOUND_DEG),
        "bounds_hold_up_to_hz": up_to,
        "max_mag_error_db_continuous": c_cont["max_mag_error_db"],
        "max_phase_error_deg_continuous": c_cont["max_phase_error_deg"],
        "max_mag_error_db_split_zoh": c_split["max_mag_error_db"],
        "max_phase_error_deg_split_zoh": c_split["max_phase_error_deg"],
        "min_coherence": float(np.min(est.coherence)),
        "periods": est.n_periods, "discarded_periods": cfg.discard_periods, "period_s": p / fs,
        "peak_input_v": peak_u, "peak_drive": peak_d, "drive_unit": exc["drive_unit"],
        "drive_limit": exc["drive_limit"], "max_slew_per_s": slew, "slew_limit_per_s": exc["slew_limit_per_s"],
        "peak_output_um": float(np.max(np.abs(y))),
        "sensor_noise_rms": node_params("tube_sim", params, {"hysteresis_enabled": bool(args.hysteresis)})[
            "sensor_noise_rms"] if args.hardware == "sim" else None,
        "wall_time_s": run["wall_time_s"], "total_time_s": round(time.monotonic() - t_start, 3),
        "csv": str(csv_path), "png": str(png_path), "bag": run["bag"],
    }


def _write_frf_csv(csv_path: Path, est, h_zoh, h_cont) -> None:
    """One row per line: measured and model magnitude and phase, coherence, amplitudes."""
    with csv_path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["f_hz", "measured_mag_db", "measured_phase_deg", "model_mag_db", "model_phase_deg", "coherence",
                    "model_continuous_mag_db", "model_continuous_phase_deg", "measured_std_db", "u_amplitude_v",
                    "y_amplitude_um"])
        for i, f in enumerate(est.f_hz):
            w.writerow([f"{f:.6g}", f"{est.magnitude_db[i]:.6f}", f"{est.phase_deg[i]:.4f}",
                        f"{20 * np.log10(abs(h_zoh[i])):.6f}", f"{np.degrees(np.angle(h_zoh[i])):.4f}",
                        f"{est.coherence[i]:.8f}", f"{20 * np.log10(abs(h_cont[i])):.6f}",
                        f"{np.degrees(np.angle(h_cont[i])):.4f}",
                        f"{20 * np.log10(1 + abs(est.h_std[i]) / abs(est.h[i])):.6f}",
                        f"{est.u_amplitude[i]:.6g}", f"{est.y_amplitude[i]:.6g}"])


def _bode_png(path: Path, est, model, fs: float, args) -> None:
    fd = np.geomspace(max(1.0, 0.5 * est.f_hz.min()), min(fs / 2 * 0.95, 2 * est.f_hz.max()), 2000)
    hz = model.zoh_frequency_response(fd, fs)
    hc = model.frequency_response(fd)
    ph_model = np.degrees(np.unwrap(np.angle(hz)))
    ph_cont = np.degrees(np.unwrap(np.angle(hc)))
    # Measured phase placed on the model's unwrapped branch (the error is wrapped).
    ref_at = np.interp(est.f_hz, fd, ph_model)
    ph_meas = ref_at + frfmod.wrap_deg(est.phase_deg - np.degrees(np.angle(model.zoh_frequency_response(est.f_hz,
                                                                                                       fs))))
    fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(7.5, 6.5))
    label = {"voltage": "voltage drive, Table 1", "charge": "charge drive, Table 2"}.get(args.drive, args.drive)
    a1.semilogx(fd, 20 * np.log10(np.abs(hz)), "-", color="C0", lw=1.5, label="model (ZOH, 63 kHz)")
    a1.semilogx(fd, 20 * np.log10(np.abs(hc)), "--", color="0.5", lw=0.8, label="model (continuous)")
    a1.semilogx(est.f_hz, est.magnitude_db, ".", color="k", ms=5, label="measured through the topics")
    a1.set_ylabel("magnitude [dB re 1 um/V]")
    a1.grid(True, which="both", alpha=0.3)
    a1.legend(loc="lower left", fontsize=8)
    a1.set_title(f"Frequency response, {label}: amplifier_input -> measured_position")
    a2.semilogx(fd, ph_model, "-", color="C0", lw=1.5)
    a2.semilogx(fd, ph_cont, "--", color="0.5", lw=0.8)
    a2.semilogx(est.f_hz, ph_meas, ".", color="k", ms=5)
    a2.set_ylabel("phase [deg]")
    a2.set_xlabel("frequency [Hz]")
    a2.grid(True, which="both", alpha=0.3)
    a2.set_xlim(fd[0], fd[-1])
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# -------------------------------------------------------------------------------- hysteresis
def cmd_hysteresis(args) -> int:
    t_start = time.monotonic()
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    cfg = RunConfig(drive=args.drive, feedforward="dc", frequency_hz=args.freq, periods=args.periods,
                    params_files=run_params(args), hardware=args.hardware,
                    bag_dir=out / f"bag_hysteresis_{args.drive}_{args.freq:g}Hz")
    with GraphSession(args.domain_id, args.namespace) as session:
        run = run_experiment(cfg, session, namespace=args.namespace, log_dir=out / "logs")
    s = load_run(run["bag"], ["desired_position", "measured_position"])
    period = int(round(s["desired_position"].sample_rate / args.freq))
    start = s["desired_position"].first_sample + cfg.discard_periods * period
    stop = start + args.periods * period
    w = complete_windows(s, start, stop)
    yd, y = w["desired_position"], w["measured_position"]
    rising, falling = branch_crossings(yd, y, 0.0, crossing_fit_half_width(period))
    stem = f"hysteresis_{args.drive}_{args.freq:g}Hz"
    csv_path = out / f"{stem}.csv"
    np.savetxt(csv_path, np.column_stack([np.arange(start, stop), yd, y]), delimiter=",",
               header="sample,desired_um,measured_um", comments="", fmt=["%d", "%.6f", "%.6f"])
    png_path = out / f"{stem}.png"
    # The loop average needs a whole-sample repeat: one cycle where fs / f is an integer (then
    # it is ``period``), else k cycles (75 Hz at 62 500 S/s: 2500 samples, 3 cycles).
    repeat = whole_sample_repeat(args.freq, s["desired_position"].sample_rate) or (period, 1)
    _loop_png(png_path, yd, y, rising, falling, run, args, repeat)
    paper_pct = paper.HYSTERESIS_10HZ_PERCENT.get(args.drive) if args.freq == 10 else None
    print(f"{args.drive} drive, DC gain, {args.freq:g} Hz: hysteresis {run['hysteresis_width_um']:.4f} um = "
          f"{run['hysteresis_width_percent']:.2f} % of the {cfg.range_um:g} um range"
          + (f" (paper Fig. 4: {paper_pct} %)" if paper_pct else "")
          + f"; rms error {run['rms_error_percent']:.3f} %, peak input {run['peak_input_v']:.3f} V", flush=True)
    result = {
        "drive": args.drive, "drive_mode": run["drive_mode"], "frequency_hz": args.freq,
        "hysteresis_width_percent": run["hysteresis_width_percent"], "hysteresis_width_um": run["hysteresis_width_um"],
        "paper_hysteresis_width_percent": paper_pct,
        "rising_crossings": len(rising), "falling_crossings": len(falling),
        "rms_error_percent": run["rms_error_percent"], "peak_input_v": run["peak_input_v"],
        "periods": args.periods, "discarded_periods": cfg.discard_periods,
        "wall_time_s": run["wall_time_s"], "total_time_s": round(time.monotonic() - t_start, 3),
        "csv": str(csv_path), "png": str(png_path), "bag": run["bag"],
    }
    (out / f"{stem}.json").write_text(json.dumps(result, indent=2))
    print_json(result)
    return 0


def _loop_png(path: Path, yd, y, rising, falling, run, args, repeat: tuple[int, int]) -> None:
    """The loop; ``repeat`` = (samples, cycles) of the whole-sample repeat the average is taken over."""
    fig, ax = plt.subplots(figsize=(5.6, 5.6))
    period, cycles = repeat
    n = len(yd) // period
    ax.plot(yd, y, "-", color="0.75", lw=0.4, label=f"measured, {args.periods} periods")
    ax.plot(yd[:period], np.nanmean(y[:n * period].reshape(n, period), axis=0), "-", color="k", lw=1.2,
            label="period average" if cycles == 1 else f"average over {cycles}-cycle repeats")
    ax.plot([-2.2, 2.2], [-2.2, 2.2], ":", color="0.6", lw=0.8, label="output = input")
    hi, lo = float(np.mean(falling)), float(np.mean(rising))
    ax.plot([0, 0], [lo, hi], "o", color="C3", ms=4, label="output at zero input")
    for a, b in ((hi + 0.45, hi), (lo - 0.45, lo)):
        ax.annotate("", xy=(0, b), xytext=(0, a), arrowprops=dict(arrowstyle="->", color="C3", lw=1.2))
    ax.text(0.12, lo - 0.75, f"width at zero input\n{run['hysteresis_width_um']:.3f} um "
            f"({run['hysteresis_width_percent']:.2f} % of range)", color="C3", fontsize=9, va="center")
    lab = {"voltage": "(a) voltage actuation", "charge": "(b) charge actuation"}.get(args.drive, args.drive)
    ax.set_title(f"{lab}, {args.freq:g} Hz DC-gain triangle")
    ax.set_xlabel("input: desired position y_d [um]")
    ax.set_ylabel("output: measured position y [um]")
    lim = 1.1 * max(np.nanmax(np.abs(yd)), np.nanmax(np.abs(y)))
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def describe_excitation(exc: dict, kind: str, fs: float, p: int) -> str:
    """One line on a designed excitation: its lines, period and predicted peaks against the limits."""
    return (f"excitation: {kind}, {len(exc['bins'])} lines {exc['bins'][0] * fs / p:g}-"
            f"{exc['bins'][-1] * fs / p:g} Hz, period {p} samples ({p / fs:g} s), crest factor "
            f"{exc['crest_factor']:.2f}; predicted peak input {exc['predicted_peak_input_v']:.3f} V, drive "
            f"{exc['predicted_peak_drive']:.4g} {exc['drive_unit']} (limit {exc['drive_limit']:.4g}), slew "
            f"{exc['predicted_max_slew_per_s']:.4g} {exc['drive_unit']}/s (limit {exc['slew_limit_per_s']:.4g}), "
            f"output {exc['predicted_peak_output_um']:.3f} um")


# ----------------------------------------------------------------------------------- parser
def register(sub) -> None:
    p = sub.add_parser("frf", help="frequency response through the topics vs Table 1 / Table 2 (Fig. 2)")
    p.add_argument("--drive", choices=DRIVE_CHOICES, default="voltage")
    p.add_argument("--excitation", choices=["multisine", "chirp"], default="multisine")
    p.add_argument("--f-min", type=float, default=10.0, help="lowest line [Hz]")
    p.add_argument("--f-max", type=float, default=5000.0, help="highest line [Hz]")
    p.add_argument("--lines", type=int, default=100, help="log-spaced lines (fewer where the 2 Hz grid is coarser)")
    p.add_argument("--period-s", type=float, default=0.5, help="multisine period [s] (grid 1/period)")
    p.add_argument("--periods", type=int, default=8, help="whole periods averaged (after 2 discarded)")
    p.add_argument("--level", type=float, default=0.5, help="fraction of the amplifier/ADC limits used")
    p.add_argument("--seed", type=int, default=0, help="seed of the multisine phases")
    p.add_argument("--hysteresis", action="store_true", help="keep the tube_sim's hysteresis on")
    add_common(p)
    p.set_defaults(func=cmd_frf)

    p = sub.add_parser("hysteresis", help="DC-gain hysteresis loop (Fig. 4)")
    p.add_argument("--drive", choices=DRIVE_CHOICES, default="voltage")
    p.add_argument("--freq", type=float, default=10.0, help="triangle frequency [Hz]")
    p.add_argument("--periods", type=int, default=60,
                   help="steady-state periods analysed (many: the width is a difference of noisy crossings)")
    add_common(p)
    p.set_defaults(func=cmd_hysteresis)
