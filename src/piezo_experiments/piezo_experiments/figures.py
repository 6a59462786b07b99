"""The paper's figures, computed from recorded bags (matplotlib, Agg backend).

Every function here takes run results (the dicts :func:`piezo_experiments.runner.run_experiment`
returns, of which only ``bag``, ``frequency_hz``, ``discarded_periods`` and
``measured_periods`` are used) and reads the samples from the bag with
:func:`piezo_bringup.bagio.load_waveforms`, so anyone can redraw a figure from a recording.

- :func:`fig3_trajectories`: output versus desired trajectory, rows DC gain / feedforward,
  columns voltage / charge (Fig. 3), one frequency; :func:`fig3_paper_layout`: the paper's
  three rows (10 Hz DC, 75 Hz DC, 75 Hz feedforward).
- :func:`fig4_hysteresis`: 10 Hz DC-gain input versus output loops, voltage and charge (Fig. 4).
- :func:`fig5_feedforward_loops`: 75 Hz feedforward input versus output and desired versus
  output (Fig. 5 (a)-(c)).
- :func:`error_vs_frequency`: rms error of the four methods versus frequency, the paper's
  Table 3 as markers.
- :func:`fig2_bode`: measured frequency response (CSV of ``piezo-experiment frf``) against
  the Table 1 / Table 2 models (Fig. 2).
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
from pathlib import Path

import matplotlib
import numpy as np
from piezo_bringup.analysis import run_window, steady_state_stats
from piezo_bringup.tracking import branch_crossings, crossing_fit_half_width
from piezo_model.defaults import SAMPLE_RATE_HZ
from piezo_model.drives import MODEL_FOR_QUANTITY
from piezo_model.lti import load_model

from piezo_experiments import paper

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402 - after the backend is chosen

__all__ = ["RunData", "load_run", "analysis_figures", "demo_figures", "report_figures", "fig2_bode",
           "fig3_trajectories", "fig3_paper_layout", "fig4_hysteresis", "fig5_feedforward_loops", "error_vs_frequency",
           "table_from_bags", "read_frf_csv", "report_markdown"]

OTHER_COLOR = "tab:purple"   # a run whose drive the bag does not say
COLORS = {"voltage_dc": "tab:red", "voltage_ff": "tab:orange", "charge_dc": "tab:blue", "charge_ff": "tab:green"}
MARKERS = {"voltage_dc": "s", "voltage_ff": "D", "charge_dc": "o", "charge_ff": "^"}
DRIVE_TITLES = {"voltage": "voltage drive", "charge": "charge drive"}
INPUT_TITLES = {"dc": "DC-gain input", "ff": "inverse feedforward"}


@dataclasses.dataclass
class RunData:
    """The steady-state window of one recorded run (the samples the rms error is computed on)."""

    frequency_hz: float
    sample_rate: float
    period: int
    t_s: np.ndarray              # time from the window start
    desired: np.ndarray          # um
    measured: np.ndarray         # um
    u: np.ndarray                # amplifier input (feedforward output)
    drive: np.ndarray            # amplifier output
    u_unit: str
    drive_unit: str
    rms_error_percent: float
    hysteresis_width_percent: float
    rising: np.ndarray           # output at the rising mid-range crossings of the desired trajectory
    falling: np.ndarray
    u_at_rising: np.ndarray      # input at the same crossings
    u_at_falling: np.ndarray
    range_um: float = 4.0


def load_run(run: dict, range_um: float = 4.0) -> RunData:
    """Load the steady-state window of ``run`` (a run_experiment result) from its bag."""
    f = float(run["frequency_hz"])
    # The window and the statistics of the experiments' own analysis, so figure and table agree.
    start, period, arrays, series = run_window(run["bag"], f, int(run["discarded_periods"]),
                                               int(run["measured_periods"]), run.get("window_first_sample"))
    yd, y, uu = (arrays[t] for t in ("desired_position", "measured_position", "amplifier_input"))
    dd = arrays.get("drive", np.full(len(yd), np.nan))
    stats = steady_state_stats(yd, y, period, start, range_um)
    k = crossing_fit_half_width(period)
    rising, falling = branch_crossings(yd, y, fit_half_width=k)
    u_r, u_f = branch_crossings(yd, uu, fit_half_width=k)
    fs = series["desired_position"].sample_rate
    u, dr = series["amplifier_input"], series.get("drive")
    return RunData(f, fs, period, np.arange(len(yd)) / fs, yd, y, uu, dd, u.unit or "V", dr.unit if dr else "",
                   float(stats.rms_error_percent), float(stats.hysteresis_width_percent), rising, falling, u_r, u_f,
                   range_um)


def _save(fig, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def _paper_value(method: str, f_hz: float):
    return (paper.table3_row(f_hz) or {}).get(method)


# --------------------------------------------------------------------------- Fig. 3

def _trajectory_panel(ax, data: RunData, method: str, show_periods: int = 2) -> None:
    n = min(len(data.t_s), show_periods * data.period)
    t_ms = 1e3 * data.t_s[:n]
    ax.plot(t_ms, data.measured[:n], "-", color=COLORS.get(method, OTHER_COLOR), lw=1.1, label="output $y$")
    ax.plot(t_ms, data.desired[:n], ":", color="k", lw=1.4, label="desired $y_d$", zorder=4)
    theirs = _paper_value(method, data.frequency_hz)
    ptxt = f" (paper {theirs:.2f} %)" if theirs else ""
    ax.set_title(f"{paper.METHOD_LABELS.get(method, method)}, {data.frequency_hz:g} Hz\n"
                 f"rms error {data.rms_error_percent:.2f} %{ptxt}", fontsize=9)
    ax.set_xlabel("time [ms]")
    ax.set_ylabel("position [µm]")
    ax.grid(True, alpha=0.3)


def fig3_trajectories(runs: dict, path: Path, show_periods: int = 2) -> Path:
    """Fig. 3 at one frequency: ``runs`` maps the four method keys to run results."""
    fig, axes = plt.subplots(2, 2, figsize=(10, 6.5), sharex=True, sharey=True)
    f = None
    for i, inp in enumerate(("dc", "ff")):
        for j, drive in enumerate(("voltage", "charge")):
            key = f"{drive}_{inp}"
            ax = axes[i, j]
            if key not in runs:
                ax.text(0.5, 0.5, "not run", ha="center", va="center", transform=ax.transAxes)
                continue
            data = load_run(runs[key])
            f = data.frequency_hz
            _trajectory_panel(ax, data, key, show_periods)
            if not ax.get_subplotspec().is_last_row():
                ax.set_xlabel("")
            if j:
                ax.set_ylabel("")
    axes[0, 0].legend(loc="upper right", fontsize=8)
    fig.suptitle(f"Fig. 3: output (solid) versus desired (dotted) trajectory at {f:g} Hz; rows DC gain / "
                 f"feedforward, columns voltage / charge drive" if f else "Fig. 3", y=1.0)
    fig.tight_layout()
    return _save(fig, path)


def fig3_paper_layout(runs_10: dict, runs_75: dict, path: Path, show_periods: int = 2) -> Path:
    """The paper's Fig. 3 layout: rows 10 Hz DC gain, 75 Hz DC gain, 75 Hz feedforward."""
    rows = [("10 Hz, DC gain", runs_10, "dc"), ("75 Hz, DC gain", runs_75, "dc"), ("75 Hz, feedforward", runs_75, "ff")]
    fig, axes = plt.subplots(3, 2, figsize=(10, 9), sharey=True)
    for i, (_, runs, inp) in enumerate(rows):
        for j, drive in enumerate(("voltage", "charge")):
            key = f"{drive}_{inp}"
            ax = axes[i, j]
            if key not in runs:
                ax.text(0.5, 0.5, "not run", ha="center", va="center", transform=ax.transAxes)
                continue
            _trajectory_panel(ax, load_run(runs[key]), key, show_periods)
            if j:
                ax.set_ylabel("")
    axes[0, 0].legend(loc="upper right", fontsize=8)
    fig.suptitle("Fig. 3: output (solid) and desired (dotted) trajectories; columns voltage / charge drive", y=1.0)
    fig.tight_layout()
    return _save(fig, path)


# --------------------------------------------------------------------------- Figs. 4 and 5

def _width_arrow(ax, x: float, data: RunData, color="k") -> None:
    """Mark the output deviation between the branches at mid-range (the paper's arrows)."""
    if not (len(data.rising) and len(data.falling)):
        return
    lo, hi = sorted((float(np.mean(data.rising)), float(np.mean(data.falling))))
    span = 0.18 * data.range_um
    kw = dict(arrowstyle="-|>", color=color, lw=1.3, mutation_scale=12)
    ax.annotate("", xy=(x, hi), xytext=(x, hi + span), arrowprops=kw)
    ax.annotate("", xy=(x, lo), xytext=(x, lo - span), arrowprops=kw)
    ax.plot([x, x], [lo, hi], "o", color=color, ms=3.5, zorder=5)


def _period_mean(x: np.ndarray, period: int) -> np.ndarray:
    n = len(x) // period
    if n < 1:
        return x
    return np.nanmean(x[: n * period].reshape(n, period), axis=0)


def _loop_panel(ax, data: RunData, method: str, x: str, letter: str, paper_width: float | None) -> None:
    xs = data.u if x == "input" else data.desired
    color = COLORS.get(method, OTHER_COLOR)
    ax.plot(xs, data.measured, "-", color=color, lw=0.5, alpha=0.35, label="every sample")
    xm_, ym_ = _period_mean(xs, data.period), _period_mean(data.measured, data.period)
    ax.plot(np.append(xm_, xm_[:1]), np.append(ym_, ym_[:1]), "-", color=color, lw=1.4,
            label=f"mean of {len(xs) // data.period} periods")
    ax.legend(loc="lower right", fontsize=7.5)
    if x == "input":
        ax.set_xlabel(f"input to the amplifier u [{data.u_unit}]")
        xm = float(np.nanmean(np.concatenate([data.u_at_rising, data.u_at_falling]))) \
            if len(data.u_at_rising) + len(data.u_at_falling) else 0.0
    else:
        ax.set_xlabel("desired output $y_d$ [µm]")
        xm = 0.0
    ax.set_ylabel("output y [µm]")
    width_um = data.hysteresis_width_percent * data.range_um / 100
    ptxt = f"\npaper {paper_width:g} %" if paper_width is not None else ""
    if x != "input" or method.endswith("_dc"):
        _width_arrow(ax, xm, data)
        ax.text(0.04, 0.96, f"hysteresis {width_um:.3f} µm\n= {data.hysteresis_width_percent:.2f} % of range{ptxt}",
                transform=ax.transAxes, va="top", fontsize=8, bbox=dict(fc="white", ec="0.7", alpha=0.9))
    ax.set_title(f"({letter}) {paper.METHOD_LABELS.get(method, method)}, {data.frequency_hz:g} Hz", fontsize=9)
    ax.grid(True, alpha=0.3)


def fig4_hysteresis(runs_10: dict, path: Path) -> Path:
    """Fig. 4: 10 Hz DC-gain input versus output, (a) voltage, (b) charge drive."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.3))
    for ax, drive, letter in zip(axes, ("voltage", "charge"), "ab"):
        key = f"{drive}_dc"
        if key not in runs_10:
            ax.text(0.5, 0.5, "not run", ha="center", va="center", transform=ax.transAxes)
            continue
        _loop_panel(ax, load_run(runs_10[key]), key, "input", letter, paper.HYSTERESIS_10HZ_PERCENT[drive])
    fig.suptitle("Fig. 4: hysteresis loops for a 10 Hz ±2 µm desired output (width at mid-range between the arrows)")
    fig.tight_layout()
    return _save(fig, path)


def fig5_feedforward_loops(runs_75: dict, path: Path) -> Path:
    """Fig. 5: 75 Hz feedforward; (a) voltage input vs output, (b) voltage / (c) charge desired vs output."""
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.3))
    hyst = paper.HYSTERESIS_75HZ_FF_PERCENT
    panels = [("voltage_ff", "input", "a", None), ("voltage_ff", "desired", "b", hyst["voltage"]),
              ("charge_ff", "desired", "c", hyst["charge"])]
    for ax, (key, x, letter, pw) in zip(axes, panels):
        if key not in runs_75:
            ax.text(0.5, 0.5, "not run", ha="center", va="center", transform=ax.transAxes)
            continue
        _loop_panel(ax, load_run(runs_75[key]), key, x, letter, pw)
    fig.suptitle("Fig. 5: 75 Hz feedforward: (a) input versus output, (b, c) desired versus output")
    fig.tight_layout()
    return _save(fig, path)


# --------------------------------------------------------------------------- error vs frequency

def error_vs_frequency(table: dict, path: Path) -> Path:
    """Rms error (log scale) versus frequency: ours as lines, the paper's Table 3 as open markers."""
    fig, ax = plt.subplots(figsize=(8, 6))
    for i, m in enumerate(paper.METHODS):
        fs = sorted(f for f in table if m in table[f])
        if fs:
            ax.plot(fs, [table[f][m] for f in fs], "-", marker=MARKERS[m], color=COLORS[m], ms=5,
                    label=f"{paper.METHOD_LABELS[m]} (ours)")
        pf = sorted(paper.TABLE3)
        ax.plot(pf, [paper.TABLE3[f][i] for f in pf], "--", marker=MARKERS[m], mfc="none", color=COLORS[m], ms=8,
                lw=0.8, alpha=0.8, label=f"{paper.METHOD_LABELS[m]} (paper)")
    ax.set_yscale("log")
    ax.set_xlabel("triangle frequency f [Hz]")
    ax.set_ylabel("rms tracking error [% of 4 µm range]")
    ax.set_title("Table 3 as a plot: rms error versus frequency (filled: ours, open/dashed: paper)")
    ax.grid(True, which="both", alpha=0.3)
    ax.set_xticks(sorted(paper.TABLE3))
    ax.legend(fontsize=7.5, ncol=2, loc="upper center", bbox_to_anchor=(0.5, -0.13))
    fig.tight_layout()
    return _save(fig, path)


# --------------------------------------------------------------------------- Fig. 2

def _num(x):
    try:
        return float(x)
    except (TypeError, ValueError):
        return math.nan


def read_frf_csv(path: Path) -> dict:
    """Tolerant reader of a frequency-response CSV.

    Returns ``{"f_hz", "measured": complex array or None, "model": complex array or None}``;
    columns are recognised by name: a frequency column (``f``/``freq``), magnitude
    (``mag``/``gain``/``abs``, ``db`` meaning dB), phase (``phase``, ``deg`` or ``rad``) or
    ``re``/``im``; a name containing ``model``/``fit``/``table`` marks the model's columns.
    """
    with open(path, newline="") as fh:
        rows = list(csv.reader(line for line in fh if not line.startswith("#")))
    if len(rows) < 2:
        return {"f_hz": np.zeros(0), "measured": None, "model": None}
    head = [h.strip().lower() for h in rows[0]]
    cols = {h: np.array([_num(r[i]) if i < len(r) else math.nan for r in rows[1:]]) for i, h in enumerate(head)}
    fcol = next((h for h in head if h in ("f", "f_hz", "freq", "frequency", "frequency_hz", "freq_hz")), None) or \
        next((h for h in head if h.startswith("f")), head[0])
    out = {"f_hz": cols[fcol], "measured": None, "model": None}
    for which in ("measured", "model"):
        is_model = (lambda h: any(k in h for k in ("model", "fit", "table"))) if which == "model" else \
            (lambda h: not any(k in h for k in ("model", "fit", "table")))
        names = [h for h in head if h != fcol and is_model(h)]
        re_ = next((h for h in names if h.startswith("re") or "_re" in h or "real" in h), None)
        im_ = next((h for h in names if h.startswith("im") or "_im" in h or "imag" in h), None)
        mag = next((h for h in names if any(k in h for k in ("mag", "gain", "abs", "db", "amplitude"))
                    and "err" not in h), None)
        ph = next((h for h in names if "phase" in h and "err" not in h), None)
        if re_ and im_:
            out[which] = cols[re_] + 1j * cols[im_]
        elif mag and ph:
            a = cols[mag]
            a = 10 ** (a / 20) if "db" in mag else a
            p = cols[ph]
            p = p if "rad" in ph else np.deg2rad(p)
            out[which] = a * np.exp(1j * p)
    return out


def _model_response(drive: str, f_hz: np.ndarray, sample_rate: float | None = None):
    g = load_model(MODEL_FOR_QUANTITY[drive])
    return g.zoh_frequency_response(f_hz, sample_rate) if sample_rate else g.frequency_response(f_hz)


def fig2_bode(frf: dict, path: Path, sample_rate: float | None = SAMPLE_RATE_HZ) -> tuple[Path, list[str]]:
    """Fig. 2: measured (dotted) versus model (solid) magnitude and phase, both drives.

    ``frf`` maps drive -> ``{"csv": [paths]}`` (from ``piezo-experiment frf``). The model is
    Table 1 / Table 2 evaluated here on a dense grid (zero-order hold at ``sample_rate``, like
    the reference ``frf`` compares with; None: continuous), else the CSV's model columns.
    """
    notes = []
    fig, axes = plt.subplots(2, 2, figsize=(11, 6.5), sharex=True)
    fgrid = np.logspace(1, np.log10(5000), 400)
    for j, drive in enumerate(("voltage", "charge")):
        amag, aph = axes[0, j], axes[1, j]
        info = frf.get(drive) or {}
        meas = None
        for c in info.get("csv", []):
            d = read_frf_csv(Path(c))
            if d["measured"] is not None and len(d["f_hz"]):
                meas = d
                break
        if meas is not None:
            ok = np.isfinite(meas["f_hz"]) & np.isfinite(meas["measured"])
            f, g = meas["f_hz"][ok], meas["measured"][ok]
            amag.semilogx(f, 20 * np.log10(np.abs(g)), "o:", ms=3, color="k", lw=1, label="measured through the graph")
            aph.semilogx(f, np.rad2deg(np.unwrap(np.angle(g))), "o:", ms=3, color="k", lw=1)
            fgrid = np.logspace(np.log10(max(f.min(), 1.0)), np.log10(f.max()), 800) if len(f) > 1 else fgrid
        else:
            notes.append(f"Fig. 2 ({drive}): no measured frequency response ({info.get('error', 'no frf CSV')})")
            amag.text(0.5, 0.5, "no measured FRF", transform=amag.transAxes, ha="center", color="0.4")
        # The model on a dense grid (ZOH at the graph's sample rate, as the CSV's reference), else the CSV's.
        g_model, fm = _model_response(drive, fgrid, sample_rate), fgrid
        label = f"model, Table {1 if drive == 'voltage' else 2}" + (" (ZOH, 63 kHz)" if sample_rate else "")
        if g_model is None and meas is not None and meas.get("model") is not None:
            ok = np.isfinite(meas["f_hz"]) & np.isfinite(meas["model"])
            fm, g_model = meas["f_hz"][ok], meas["model"][ok]
        if g_model is not None and len(g_model):
            amag.semilogx(fm, 20 * np.log10(np.abs(g_model)), "-", color=COLORS[f"{drive}_dc"], lw=1.5, label=label)
            ph = np.rad2deg(np.unwrap(np.angle(g_model)))
            if meas is not None and len(meas["f_hz"]):
                # Same 360-degree branch as the measured curve at its first point.
                m0 = np.rad2deg(np.unwrap(np.angle(meas["measured"][np.isfinite(meas["measured"])])))[:1]
                if len(m0):
                    ph += 360 * np.round((m0[0] - np.interp(meas["f_hz"][0], fm, ph)) / 360)
            aph.semilogx(fm, ph, "-", color=COLORS[f"{drive}_dc"], lw=1.5)
        amag.set_title(f"{DRIVE_TITLES[drive]}: amplifier input [V] → position [µm]", fontsize=10)
        amag.set_ylabel("magnitude [dB re 1 µm/V]")
        aph.set_ylabel("phase [deg]")
        aph.set_xlabel("frequency [Hz]")
        for a in (amag, aph):
            a.grid(True, which="both", alpha=0.3)
        amag.legend(fontsize=8, loc="lower left")
    fig.suptitle("Fig. 2: frequency response, experimental (dotted) and transfer-function model (solid)")
    fig.tight_layout()
    return _save(fig, path), notes


# --------------------------------------------------------------------------- collections

def _runs_at(runs: dict, f_hz: float) -> dict:
    """``{method: run}`` at one frequency out of ``{run_key: run}`` (results.json's ``runs``)."""
    out = {}
    for m in paper.METHODS:
        r = runs.get(f"{m}_{float(f_hz):g}Hz")
        if r is not None:
            out[m] = r
    return out


def analysis_figures(run: dict, method: str, out: Path) -> dict:
    """The figures of one recorded run (``piezo-experiment analyse --out``), in ``out/figures/analysis.png``.

    Its trajectory (Fig. 3 style), input versus output and desired versus output (Figs. 4 and 5 style).

    ``method`` is a key of :data:`paper.METHODS` (its colour and label, the paper's numbers beside
    ours) or any label.
    """
    data = load_run(run, float(run.get("range_um", 4.0)))
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.3))
    _trajectory_panel(axes[0], data, method)
    axes[0].legend(loc="upper right", fontsize=8)
    drive = method.split("_")[0]
    dc = method.endswith("_dc")
    f = data.frequency_hz
    paper_width = paper.HYSTERESIS_10HZ_PERCENT.get(drive) if dc and f == 10 else (
        paper.HYSTERESIS_75HZ_FF_PERCENT.get(drive) if not dc and f == 75 else None)
    _loop_panel(axes[1], data, method, "input", "b", paper_width if dc else None)
    _loop_panel(axes[2], data, method, "desired", "c", None if dc else paper_width)
    fig.suptitle(f"{Path(run['bag']).name}: {data.frequency_hz:g} Hz, {int(run['measured_periods'])} periods from "
                 f"sample {int(run['window_first_sample'])}")
    fig.tight_layout()
    return {"analysis": str(_save(fig, Path(out) / "figures" / "analysis.png"))}


def demo_figures(results: dict, out: Path) -> dict:
    """Fig. 3- and Fig. 5-style PNGs of ``piezo-experiment demo`` (``results``: method -> run)."""
    out = Path(out) / "figures"
    f = next(iter(results.values()))["frequency_hz"] if results else 75.0
    pngs = {f"fig3_{f:g}hz": str(fig3_trajectories(results, out / f"fig3_trajectories_{f:g}hz.png")),
            f"fig5_{f:g}hz": str(fig5_feedforward_loops(results, out / f"fig5_feedforward_loops_{f:g}hz.png"))}
    return pngs


def table_from_bags(runs: dict, freqs=paper.FREQUENCIES_HZ) -> dict:
    """Table 3 and the 10 Hz hysteresis widths recomputed from every run's bag."""
    table: dict = {}
    hyst = {}
    diff = 0.0
    for f in freqs:
        for m, r in _runs_at(runs, f).items():
            if not Path(r["bag"]).exists():
                continue
            data = load_run(r)
            table.setdefault(f, {})[m] = data.rms_error_percent
            if r.get("rms_error_percent") is not None:
                diff = max(diff, abs(data.rms_error_percent - r["rms_error_percent"]))
            if float(f) == 10 and m.endswith("_dc"):
                hyst[m.split("_")[0]] = data.hysteresis_width_percent
    return {"table": table, "hysteresis": hyst, "max_abs_difference": diff}


def report_figures(runs: dict, frf: dict, figdir: Path) -> tuple[dict, list[str]]:
    """All report PNGs; returns ``({name: path}, notes)``."""
    figdir = Path(figdir)
    pngs, notes = {}, []
    r10, r75 = _runs_at(runs, 10), _runs_at(runs, 75)
    p, n = fig2_bode(frf, figdir / "fig2_bode.png")
    pngs["fig2_bode"] = p
    notes += n
    if r10 and r75:
        pngs["fig3_paper_layout"] = fig3_paper_layout(r10, r75, figdir / "fig3_trajectories.png")
    if r10:
        pngs["fig3_10hz"] = fig3_trajectories(r10, figdir / "fig3_trajectories_10hz.png")
        pngs["fig4_hysteresis_10hz"] = fig4_hysteresis(r10, figdir / "fig4_hysteresis_10hz.png")
    if r75:
        pngs["fig3_75hz"] = fig3_trajectories(r75, figdir / "fig3_trajectories_75hz.png")
        pngs["fig5_75hz"] = fig5_feedforward_loops(r75, figdir / "fig5_feedforward_loops_75hz.png")
    pngs["error_vs_frequency"] = error_vs_frequency(table_from_bags(runs)["table"], figdir / "error_vs_frequency.png")
    return pngs, notes


def report_markdown(out: Path, pngs: dict, notes: list, recomputed: dict, fidelity: dict, table_md: str,
                    fidelity_md: str, config: dict, frf: dict) -> str:
    """report.md text (image links relative to ``out``)."""
    def img(name, caption):
        if name not in pngs:
            return [f"*{caption}: not available (runs missing).*", ""]
        rel = os.path.relpath(pngs[name], out)
        return [f"![{caption}]({rel})", "", f"*{caption}*", ""]

    hyst = recomputed["hysteresis"]
    lines = ["# Charge control + inverse feedforward: reproduction report", "",
             "Every number and figure below is computed from the rosbag2 recordings in `bags/` "
             "(`piezo_bringup.bagio.load_waveforms`); `piezo-experiment report --out DIR` redraws them.", "",
             f"- parameters: {', '.join(Path(p).name for p in config.get('params_files', []))} "
             f"(sha256 {config.get('params_sha256', '?')}), {config.get('periods', '?')} measured periods per run",
             f"- Table 3 recomputed from the bags; largest difference to results.json: "
             f"{recomputed['max_abs_difference']:.2e} % of range", ""]
    lines += ["## Fig. 2: frequency response, measured through the graph versus model", ""]
    lines += img("fig2_bode", "Fig. 2: Bode plots, voltage and charge drive; dotted measured, solid Table 1/2 model")
    for drive, info in frf.items():
        for png in info.get("png", []):
            lines += [f"![frf {drive}]({os.path.relpath(png, out)})", ""]
    lines += [f"- {n}" for n in notes] + ([""] if notes else [])
    lines += ["## Fig. 3: output versus desired trajectories", ""]
    lines += img("fig3_paper_layout", "Fig. 3 (paper layout): rows 10 Hz DC gain, 75 Hz DC gain, 75 Hz feedforward")
    lines += img("fig3_10hz", "Fig. 3 at 10 Hz: rows DC gain / feedforward, columns voltage / charge")
    lines += img("fig3_75hz", "Fig. 3 at 75 Hz: rows DC gain / feedforward, columns voltage / charge")
    lines += ["## Fig. 4: 10 Hz hysteresis loops", ""]
    lines += img("fig4_hysteresis_10hz", "Fig. 4: input versus output at 10 Hz, (a) voltage, (b) charge drive")
    if hyst:
        lines += ["Hysteresis width (DC gain, 10 Hz): " + ", ".join(
            f"{d} {v:.2f} % of range (paper {paper.HYSTERESIS_10HZ_PERCENT[d]:g} %)" for d, v in hyst.items()), ""]
    lines += ["## Fig. 5: 75 Hz feedforward loops", ""]
    lines += img("fig5_75hz", "Fig. 5: (a) voltage feedforward input versus output, (b) voltage and (c) charge "
                              "desired versus output")
    lines += ["## Error versus frequency", ""]
    lines += img("error_vs_frequency", "rms error versus frequency, four methods; open markers: paper's Table 3")
    if "ilc_error_vs_iteration" in pngs:
        lines += ["## Beyond the paper: iterative learning", ""]
        lines += img("ilc_error_vs_iteration", "rms error versus learning iteration (table3 --ilc), raw and "
                     "period-averaged, noise floor dashed")
    lines += ["## Table 3, side by side with the paper", "",
              "rms error in % of the 4 µm range; each cell: ours (paper, x ours/paper).", "", table_md, "",
              "## Fidelity to the paper", "", fidelity_md, ""]
    return "\n".join(lines)
