"""``piezo-experiment table3`` and ``piezo-experiment report``.

``table3`` runs the paper's four methods (voltage / charge drive, DC-gain input / optimal inverse
feedforward) at the eleven frequencies of Table 3, each through the node graph and recorded as a
rosbag2 bag, and writes ``table3.csv``, ``table3.md`` and ``results.json`` (updated after every
run, so an interrupted sweep keeps what it finished; ``--resume`` reuses it). The fidelity
criteria against the paper are evaluated and reported. ``--ilc`` adds the iterative-learning
columns: ``voltage_ilc_repeatable`` / ``charge_ilc_repeatable`` (the rms of the period-averaged
error: the position error learning acts on, the sensor noise averaged out) and, beside them,
``voltage_ilc_raw`` / ``charge_ilc_raw`` (the raw rms error, which no method can take below the
sensor noise). The same names mean the same statistics in table3.csv, table3_ilc.csv and the JSON.

``report`` reuses (or runs) that sweep and writes ``report.md`` with Figs. 2-5, error versus
frequency and Table 3 next to the paper, every figure computed from the bags.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import time
from pathlib import Path

from piezo_experiments import characterise, figures, learning, paper
from piezo_experiments.common import add_common, print_json, run_params
from piezo_experiments.records import config_fingerprint, load_json
from piezo_experiments.table3.fidelity import evaluate_fidelity, format_fidelity
from piezo_experiments.table3.sweep import RESULTS_FILE, summarise, sweep
from piezo_experiments.table3.tables import COLUMNS, ILC_COLUMNS, markdown_table, table_rows, write_csv

__all__ = ["cmd_report", "cmd_table3", "register"]


def _print_table(table: dict, freqs) -> None:
    print()
    print(f"{'f (Hz)':>7}" + "".join(f"{m:>22}" for m in paper.METHODS))
    for f in freqs:
        cells = []
        for m, theirs in zip(paper.METHODS, paper.TABLE3.get(f, (None,) * 4)):
            v = table.get(f, {}).get(m)
            cells.append(f"{'-':>22}" if v is None else f"{v:9.3f} ({theirs:7.3f})".rjust(22))
        print(f"{f:7g}" + "".join(cells))
    print("  (ours, paper in brackets; rms error in % of the 4 um range)")


def _freqs(args):
    return tuple(args.freqs) if args.freqs else paper.FREQUENCIES_HZ


def cmd_table3(args) -> int:
    out = Path(args.out)
    freqs = _freqs(args)
    methods = tuple(args.methods) if args.methods else tuple(paper.METHODS)
    params = run_params(args, "paper.yaml")
    t0 = time.monotonic()
    interrupted = False
    try:
        data = sweep(out, params, freqs, methods, args.periods, args.resume, args.domain_id,
                     hardware=args.hardware, namespace=args.namespace)
    except KeyboardInterrupt:
        interrupted = True
        data = load_json(out / RESULTS_FILE)
    summary = summarise(out, data, freqs, interrupted, time.monotonic() - t0)
    table = {row["f_hz"]: {m: row[m] for m in paper.METHODS if row[m] is not None} for row in summary["table3"]}
    _print_table(table, freqs)
    if args.ilc and not interrupted:
        try:
            summary["ilc"] = ilc_columns(out, params, freqs, args)
        except KeyboardInterrupt:
            interrupted = True
        else:
            for row in summary["table3"]:
                row.update(summary["ilc"]["rows"].get(f"{row['f_hz']:g}", {}))
            write_csv(Path(summary["files"]["csv"]), summary["table3"], COLUMNS + ILC_COLUMNS)
    print()
    print("fidelity to the paper:")
    print(format_fidelity(summary["fidelity"]))
    print(f"wrote {summary['files']['csv']}, {summary['files']['md']}, {summary['files']['results']}")
    if interrupted:
        print("interrupted; finished runs are kept (rerun with --resume to continue)", file=sys.stderr)
    print_json(summary)
    if interrupted:
        return 130
    missing = [row["f_hz"] for row in summary["table3"] for m in methods if row.get(m) is None]
    return 1 if summary["runs_failed"] or missing else 0


def ilc_columns(out: Path, params: list, freqs, args) -> dict:
    """``table3 --ilc``: the learned columns (:data:`~piezo_experiments.table3.tables.ILC_COLUMNS`).

    They also go to table3_ilc.csv.
    """
    def progress(key, r):
        print(f"  {key}: raw {r['final_raw_rms_percent']:.3f} %, "
              f"repeatable {r['final_repeatable_rms_percent']:.3f} %", flush=True)

    ilc = learning.ilc_columns(out, params, freqs, args.ilc_iterations, domain_id=args.domain_id,
                               resume=args.resume, progress=progress, hardware=args.hardware,
                               namespace=args.namespace)
    floor = learning.noise_floor_percent(params)
    rows = {}
    for f in freqs:
        raw, rep = ilc["table"].get(f, {}), ilc["repeatable"].get(f, {})
        row = {}
        for drive in ("voltage", "charge"):
            key = f"{drive}_ilc"
            row[f"{key}_repeatable"] = None if rep.get(key) is None else round(float(rep[key]), 4)
            row[f"{key}_raw"] = None if raw.get(key) is None else round(float(raw[key]), 4)
        rows[f"{f:g}"] = row
    write_csv(out / "table3_ilc.csv", [{"f_hz": f, **rows[f"{f:g}"]} for f in freqs], ("f_hz",) + ILC_COLUMNS)
    print(f"iterative learning ({args.ilc_iterations} iterations at most), rms error in % of the range "
          f"(sensor noise floor {floor:.3f} %): repeatable (period-averaged) / raw")
    for f in freqs:
        row = rows[f"{f:g}"]
        cells = []
        for drive in ("voltage", "charge"):
            rep, raw = row[f"{drive}_ilc_repeatable"], row[f"{drive}_ilc_raw"]
            cells.append(f"{rep if rep is not None else math.nan:10.3f} /{raw if raw is not None else math.nan:7.3f}"
                         f" (x{(rep or math.nan) / floor:.2f} floor)")
        print(f"{f:7g}" + "".join(cells))
    return {"rows": rows, "noise_floor_percent": floor,
            "repeatable_over_floor": {k: {c: v / floor for c, v in r.items() if v is not None and "repeatable" in c}
                                      for k, r in rows.items()} if floor else {},
            "iterations": ilc["iterations"],
            "iterations_used": {k: r.get("iterations") for k, r in ilc["runs"].items()},
            "csv": str(out / "table3_ilc.csv")}


# --------------------------------------------------------------------------- report
def _frf_results(out: Path, params: list, args) -> dict:
    """Fig. 2 data: ``{drive: {"csv": [paths], "png": [paths], "summary": {...}}}``.

    Reuses ``OUT/frf_<drive>/frf_<drive>.csv`` when it was measured with the same parameters;
    otherwise runs ``piezo-experiment frf`` (its log in ``OUT/frf_<drive>/frf.log``).
    """
    res: dict = {}
    for drive in ("voltage", "charge"):
        d = out / f"frf_{drive}"
        csv_path = d / f"frf_{drive}.csv"
        stamp = d / "params_sha256.txt"  # which parameters the reusable FRF was measured with
        fp = config_fingerprint(params, 0, 0.0)["params_sha256"]
        if csv_path.exists() and (not stamp.exists() or stamp.read_text().strip() != fp):
            print(f"  {csv_path} was measured with other parameters; measuring again", flush=True)
            csv_path.unlink()
        if not csv_path.exists():
            d.mkdir(parents=True, exist_ok=True)
            frf_args = _frf_namespace(args, drive, d, params)
            print(f"  running piezo-experiment frf --drive {drive} (Fig. 2), log in {d / 'frf.log'}", flush=True)
            try:
                with open(d / "frf.log", "w") as log, contextlib.redirect_stdout(log):
                    rc = characterise.cmd_frf(frf_args)
            except KeyboardInterrupt:
                raise
            except Exception as exc:  # noqa: BLE001 - report the failure in the report, keep going
                rc = f"{type(exc).__name__}: {exc}"
            if rc != 0 or not csv_path.exists():
                res[drive] = {"error": f"piezo-experiment frf --drive {drive} failed ({rc}); see {d / 'frf.log'}"}
                continue
            stamp.write_text(fp + "\n")
        info = {"csv": [str(csv_path)], "png": [str(p) for p in sorted(d.glob("frf_*.png"))], "dir": str(d)}
        js = d / f"frf_{drive}.json"
        if js.exists():
            j = json.loads(js.read_text())
            info["summary"] = {k: j.get(k) for k in ("model", "max_mag_error_db", "max_phase_error_deg",
                                                     "bounds_hold_up_to_hz", "min_coherence", "bag")}
        res[drive] = info
    return res


def _frf_namespace(args, drive: str, out: Path, params: list):
    """The arguments ``piezo-experiment frf --drive D --out OUT --params P`` would parse to."""
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    characterise.register(sub)
    argv = ["frf", "--drive", drive, "--out", str(out), "--namespace", args.namespace, "--hardware", args.hardware]
    if params:
        argv += ["--params", str(params[0])]
    if args.domain_id is not None:
        argv += ["--domain-id", str(args.domain_id)]
    return parser.parse_args(argv)


def cmd_report(args) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    params = run_params(args, "paper.yaml")
    freqs = paper.FREQUENCIES_HZ
    t0 = time.monotonic()
    try:
        data = sweep(out, params, freqs, tuple(paper.METHODS), args.periods, resume=True, domain_id=args.domain_id,
                     hardware=args.hardware, namespace=args.namespace)
    except KeyboardInterrupt:
        summary = summarise(out, load_json(out / RESULTS_FILE), freqs, True, time.monotonic() - t0)
        print("interrupted; finished runs are kept (rerun report to continue)", file=sys.stderr)
        print_json(summary)
        return 130
    summarise(out, data, freqs, False, None)
    runs = data["runs"]
    frf = {} if args.no_frf else _frf_results(out, params, args)
    figdir = out / "figures"
    pngs, notes = figures.report_figures(runs, frf, figdir)
    ilc_json = out / "ilc_results.json"
    if ilc_json.exists():  # table3 --ilc ran in this directory: add the error-versus-iteration figure
        pngs["ilc_error_vs_iteration"] = learning.ilc_figure(json.loads(ilc_json.read_text())["runs"],
                                                             figdir / "ilc_error_vs_iteration.png")
    # Table 3 recomputed from the bags (the numbers in results.json came from the same bags).
    recomputed = figures.table_from_bags(runs, freqs)
    fid = evaluate_fidelity(recomputed["table"], recomputed["hysteresis"])
    report = out / "report.md"
    report.write_text(figures.report_markdown(out, pngs, notes, recomputed, fid, markdown_table(recomputed["table"]),
                                              format_fidelity(fid, markdown=True), data.get("config", {}), frf))
    result = {"report": str(report), "figures": {k: str(v) for k, v in pngs.items()},
              "table3": table_rows(recomputed["table"], freqs), "fidelity": fid,
              "max_abs_difference_vs_results_json": recomputed["max_abs_difference"],
              "frf": frf, "runtime_s": round(time.monotonic() - t0, 1),
              "runs_ran": len(data.get("ran", [])), "runs_reused": len(data.get("reused", []))}
    print(f"wrote {report} with {len(pngs)} figures in {figdir}")
    print(format_fidelity(fid))
    print_json(result)
    return 0


def register(sub) -> None:
    p = sub.add_parser("table3", help="Table 3: 4 methods x 11 frequencies, each through the graph, recorded")
    p.add_argument("--periods", type=int, default=None,
                   help="steady-state periods measured per run (default: the whole periods in 1 s, at least 3)")
    p.add_argument("--resume", action="store_true",
                   help="reuse finished runs from OUT/results.json or their bags (same params and periods only)")
    p.add_argument("--freqs", type=float, nargs="+", help="subset of frequencies [Hz] (default: Table 3's eleven)")
    p.add_argument("--methods", nargs="+", choices=list(paper.METHODS), help="subset of methods (default: all four)")
    p.add_argument("--ilc", action="store_true", help="add the iterative-learning columns")
    p.add_argument("--ilc-iterations", type=int, default=15, help="learning iterations per ILC cell")
    add_common(p)
    p.set_defaults(func=cmd_table3)

    p = sub.add_parser("report", help="report.md with Figs. 2-5, error vs frequency and Table 3 (reuses table3's runs)")
    p.add_argument("--periods", type=int, default=None, help="steady-state periods per run (must match table3's)")
    p.add_argument("--no-frf", action="store_true", help="skip Fig. 2 (the frequency-response runs)")
    add_common(p)
    p.set_defaults(func=cmd_report)
