"""``piezo-experiment table3`` and ``piezo-experiment report``.

``table3`` runs the paper's four methods (voltage / charge drive, DC-gain input / optimal
inverse feedforward) at the eleven frequencies of Table 3, each through the node graph and
recorded as a rosbag2 bag, and writes ``table3.csv``, ``table3.md`` and ``results.json``
(updated after every run, so an interrupted sweep keeps what it finished; ``--resume``
reuses it). The fidelity criteria against the paper are evaluated and reported.

``report`` reuses (or runs) that sweep and writes ``report.md`` with Figs. 2-5, error
versus frequency and Table 3 next to the paper, every figure computed from the bags.

The pure parts (table assembly, CSV/Markdown writing, the fidelity evaluation) take plain
dicts and are unit tested without ROS.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

from piezo_bringup import paper

__all__ = ["register", "evaluate_fidelity", "write_csv", "write_markdown", "table_rows", "run_key",
           "format_fidelity", "CRITERIA"]

COLUMNS = ("f_hz",) + tuple(paper.METHODS)
RESULTS_FILE = "results.json"
# Tolerances of the fidelity criteria.
FACTOR = 2.0              # (e): each cell within this factor of the paper's value
HYST_TOL = 0.15           # (f): +-15 % (relative) of the paper's 8.8 % / 1.5 %
RED_VS_DC_MIN = 90.0      # (d): integrated method vs voltage DC gain at 75 Hz, % reduction
RED_VS_FF_MIN = 25.0      # (d): integrated method vs voltage feedforward at 75 Hz, % reduction

CRITERIA = {
    "a": "charge < voltage drive at 10, 25 and 50 Hz, for both DC-gain and feedforward input",
    "b": "feedforward < DC gain at every frequency from 50 Hz up, for both drives",
    "c": "charge + feedforward is the lowest of the four methods at every frequency",
    "d": f"at 75 Hz the integrated method cuts the voltage DC-gain error by >= {RED_VS_DC_MIN:g} % "
         f"and the voltage feedforward error by >= {RED_VS_FF_MIN:g} %",
    "e": f"each of the 44 cells within a factor of {FACTOR:g} of the paper's value",
    "f": f"10 Hz hysteresis width (DC-gain runs) 8.8 % (voltage) -> 1.5 % (charge), each within "
         f"+-{100 * HYST_TOL:g} %",
}


# --------------------------------------------------------------------------- pure parts

def run_key(method: str, f_hz: float) -> str:
    """Name of one run (results.json key and bag directory name), e.g. ``charge_ff_75Hz``."""
    return f"{method}_{float(f_hz):g}Hz"


def table_from_runs(runs: dict, freqs=paper.FREQUENCIES_HZ, methods=tuple(paper.METHODS)) -> dict:
    """``{f: {method: rms %}}`` from ``{run_key: result}``; missing runs are left out."""
    table: dict = {}
    for f in freqs:
        for m in methods:
            r = runs.get(run_key(m, f))
            if r is not None and r.get("rms_error_percent") is not None:
                table.setdefault(f, {})[m] = float(r["rms_error_percent"])
    return table


def hysteresis_from_runs(runs: dict, f_hz: float = 10) -> dict:
    """``{'voltage': %, 'charge': %}`` hysteresis width of the DC-gain runs at ``f_hz``."""
    out = {}
    for drive in ("voltage", "charge"):
        r = runs.get(run_key(f"{drive}_dc", f_hz))
        if r is not None and r.get("hysteresis_width_percent") is not None:
            out[drive] = float(r["hysteresis_width_percent"])
    return out


def table_rows(table: dict, freqs=paper.FREQUENCIES_HZ) -> list[dict]:
    """Rows keyed like the CSV (``f_hz`` + the four methods; None where a run is missing)."""
    rows = []
    for f in freqs:
        row = {"f_hz": int(f) if float(f).is_integer() else float(f)}
        for m in paper.METHODS:
            v = table.get(f, {}).get(m)
            row[m] = None if v is None else round(float(v), 4)
        rows.append(row)
    return rows


def write_csv(path: Path, table: dict, freqs=paper.FREQUENCIES_HZ) -> Path:
    """table3.csv: f_hz and the four methods' rms error in % of the range (blank = not run)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(COLUMNS)
    for row in table_rows(table, freqs):
        w.writerow([f"{row['f_hz']:g}"] + ["" if row[m] is None else f"{row[m]:.4f}" for m in paper.METHODS])
    path = Path(path)
    path.write_text(buf.getvalue())
    return path


def _ratio(ours, theirs):
    return ours / theirs if ours is not None and theirs else None


def _natural(label: str):
    """Sort key of '75Hz charge_dc'-style labels: by frequency, then the rest."""
    head, _, rest = label.partition("Hz")
    try:
        return (float(head), rest)
    except ValueError:
        return (math.inf, label)


def evaluate_fidelity(table: dict, hysteresis: dict | None = None, paper_table: dict | None = None) -> dict:
    """Evaluate criteria (a)-(f) on ``table = {f: {method: rms %}}``.

    Returns ``{letter: {"criterion", "pass", "failing", "missing"}, ..., "passed", "evaluated", "all_pass"}``.
    ``pass`` is None when a cell the criterion needs is missing (an interrupted sweep); the
    cells that violate it are listed under ``failing`` either way.
    """
    paper_table = paper.TABLE3 if paper_table is None else paper_table
    hysteresis = hysteresis or {}
    freqs = sorted(paper_table)
    cols = list(paper.METHODS)

    def val(f, m):
        return table.get(f, {}).get(m)

    out: dict = {}

    def finish(letter, failing, missing, extra=None):
        entry = {"criterion": CRITERIA[letter], "pass": (not failing) if not missing else (False if failing else None),
                 "failing": failing, "missing": sorted(set(missing), key=_natural)}
        entry.update(extra or {})
        out[letter] = entry

    # (a) charge < voltage at low frequency, both inputs.
    failing, missing = [], []
    for f in (10, 25, 50):
        for inp in ("dc", "ff"):
            c, v = val(f, f"charge_{inp}"), val(f, f"voltage_{inp}")
            if c is None or v is None:
                missing.append(f"{f}Hz {inp}")
            elif not c < v:
                failing.append({"f_hz": f, "method": f"charge_{inp}", "value": c, "versus": f"voltage_{inp}",
                                "versus_value": v})
    finish("a", failing, missing)

    # (b) feedforward < DC gain from 50 Hz up, both drives.
    failing, missing = [], []
    for f in (f for f in freqs if f >= 50):
        for drive in ("voltage", "charge"):
            ff, dc = val(f, f"{drive}_ff"), val(f, f"{drive}_dc")
            if ff is None or dc is None:
                missing.append(f"{f}Hz {drive}")
            elif not ff < dc:
                failing.append({"f_hz": f, "method": f"{drive}_ff", "value": ff, "versus": f"{drive}_dc",
                                "versus_value": dc})
    finish("b", failing, missing)

    # (c) charge + feedforward lowest of the four everywhere.
    failing, missing = [], []
    for f in freqs:
        row = {m: val(f, m) for m in cols}
        if any(v is None for v in row.values()):
            missing.append(f"{f}Hz")
            continue
        beaten = {m: v for m, v in row.items() if m != "charge_ff" and v <= row["charge_ff"]}
        if beaten:
            best = min(beaten, key=beaten.get)
            failing.append({"f_hz": f, "method": "charge_ff", "value": row["charge_ff"], "versus": best,
                            "versus_value": beaten[best]})
    finish("c", failing, missing)

    # (d) 75 Hz reductions.
    failing, missing, red = [], [], {}
    cf = val(75, "charge_ff")
    for ref, limit in (("voltage_dc", RED_VS_DC_MIN), ("voltage_ff", RED_VS_FF_MIN)):
        v = val(75, ref)
        if cf is None or v is None:
            missing.append(f"75Hz {ref}")
            continue
        r = 100.0 * (1.0 - cf / v) if v else float("nan")
        red[ref] = round(r, 2)
        if not r >= limit:
            failing.append({"f_hz": 75, "method": "charge_ff", "versus": ref, "reduction_percent": round(r, 2),
                            "required_percent": limit})
    p75 = paper_table.get(75)
    paper_red = ({"voltage_dc": round(100 * (1 - p75[3] / p75[0]), 2),
                  "voltage_ff": round(100 * (1 - p75[3] / p75[1]), 2)} if p75 else {})
    finish("d", failing, missing, {"reduction_percent": red, "paper_reduction_percent": paper_red})

    # (e) every cell within a factor of 2.
    failing, missing = [], []
    for f in freqs:
        for m, theirs in zip(cols, paper_table[f]):
            ours = val(f, m)
            if ours is None:
                missing.append(f"{f}Hz {m}")
                continue
            ratio = _ratio(ours, theirs)
            if not (ratio is not None and 1.0 / FACTOR <= ratio <= FACTOR):
                failing.append({"f_hz": f, "method": m, "value": ours, "paper": theirs,
                                "ratio": None if ratio is None else round(ratio, 3)})
    finish("e", failing, missing)

    # (f) 10 Hz hysteresis widths.
    failing, missing = [], []
    for drive, target in paper.HYSTERESIS_10HZ_PERCENT.items():
        h = hysteresis.get(drive)
        if h is None or (isinstance(h, float) and math.isnan(h)):
            missing.append(f"10Hz {drive}_dc")
            continue
        if not abs(h - target) <= HYST_TOL * target:
            failing.append({"f_hz": 10, "method": f"{drive}_dc", "hysteresis_width_percent": round(h, 3),
                            "paper": target, "allowed": [round(target * (1 - HYST_TOL), 3),
                                                         round(target * (1 + HYST_TOL), 3)]})
    finish("f", failing, missing, {"hysteresis_width_percent": {k: round(v, 3) for k, v in hysteresis.items()},
                                   "paper_hysteresis_width_percent": dict(paper.HYSTERESIS_10HZ_PERCENT)})

    letters = list(CRITERIA)
    out["passed"] = sum(1 for k in letters if out[k]["pass"] is True)
    out["evaluated"] = sum(1 for k in letters if out[k]["pass"] is not None)
    out["all_pass"] = all(out[k]["pass"] is True for k in letters)
    return out


def _describe_failure(letter: str, item: dict) -> str:
    label = paper.METHOD_LABELS.get
    if letter in "abc":
        return (f"{item['f_hz']:g} Hz: {label(item['method'])} {item['value']:.3f} % is not below "
                f"{label(item['versus'])} {item['versus_value']:.3f} %")
    if letter == "d":
        return (f"75 Hz: reduction versus {label(item['versus'])} {item['reduction_percent']:.1f} % < "
                f"{item['required_percent']:g} %")
    if letter == "e":
        r = item["ratio"]
        return (f"{item['f_hz']:g} Hz {label(item['method'])}: {item['value']:.3f} % vs paper {item['paper']:.3f} % "
                f"(x{r:.2f})" if r is not None else f"{item['f_hz']:g} Hz {item['method']}: no ratio")
    if letter == "f":
        lo, hi = item["allowed"]
        return (f"10 Hz {label(item['method'])}: hysteresis {item['hysteresis_width_percent']:.2f} % of range, "
                f"paper {item['paper']:g} % (allowed {lo:g}-{hi:g} %)")
    return json.dumps(item)


def format_fidelity(fid: dict, markdown: bool = False, max_items: int = 50) -> str:
    """Human-readable fidelity summary (plain text for the terminal or a Markdown section)."""
    lines = []
    for letter in CRITERIA:
        e = fid[letter]
        verdict = {True: "PASS", False: "FAIL", None: "n/a (incomplete)"}[e["pass"]]
        extra = ""
        if letter == "d" and e.get("reduction_percent"):
            extra = "; ours " + ", ".join(f"-{v:.1f} % vs {k}" for k, v in e["reduction_percent"].items()) + \
                    " (paper " + ", ".join(f"-{v:.1f} %" for v in e["paper_reduction_percent"].values()) + ")"
        if letter == "f" and e.get("hysteresis_width_percent"):
            extra = "; ours " + ", ".join(f"{k} {v:.2f} %" for k, v in e["hysteresis_width_percent"].items())
        if markdown:
            lines.append(f"- **({letter}) {verdict}**: {e['criterion']}{extra}")
        else:
            lines.append(f"  ({letter}) {verdict:<5} {e['criterion']}{extra}")
        indent = "    - " if markdown else "        "
        for item in e["failing"][:max_items]:
            lines.append(indent + _describe_failure(letter, item))
        if len(e["failing"]) > max_items:
            lines.append(indent + f"... {len(e['failing']) - max_items} more")
        if e["missing"]:
            shown = e["missing"][:8]
            more = f" ... ({len(e['missing'])} in all)" if len(e["missing"]) > len(shown) else ""
            lines.append(indent + "not run: " + ", ".join(shown) + more)
    lines.append(("" if markdown else "  ") + f"{fid['passed']} of {len(CRITERIA)} criteria pass"
                 + ("" if fid["evaluated"] == len(CRITERIA) else f" ({fid['evaluated']} evaluable)"))
    return "\n".join(lines)


def markdown_table(table: dict, freqs=paper.FREQUENCIES_HZ, paper_table: dict | None = None) -> str:
    """Table 3 as Markdown: each cell ``ours (paper, xratio)``."""
    paper_table = paper.TABLE3 if paper_table is None else paper_table
    head = "| f (Hz) | " + " | ".join(paper.METHOD_LABELS[m] for m in paper.METHODS) + " |"
    lines = [head, "|" + "---:|" * (1 + len(paper.METHODS))]
    for f in freqs:
        cells = []
        for m, theirs in zip(paper.METHODS, paper_table.get(f, (None,) * 4)):
            ours = table.get(f, {}).get(m)
            ratio = _ratio(ours, theirs)
            if ours is None:
                cells.append(f"- ({theirs:.3f})" if theirs else "-")
            else:
                cells.append(f"{ours:.3f} ({theirs:.3f}, x{ratio:.2f})" if ratio is not None else f"{ours:.3f}")
        lines.append(f"| {f:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_markdown(path: Path, table: dict, fidelity: dict, freqs=paper.FREQUENCIES_HZ, meta: dict | None = None,
                   hysteresis: dict | None = None) -> Path:
    """table3.md: ours next to the paper's values with the ratio, and the fidelity section."""
    meta = meta or {}
    n = sum(len(v) for v in table.values())
    lines = ["# Table 3: rms tracking error, % of the 4 um operating range", "",
             "Each cell: **ours** (paper, x ours/paper). Methods: DC gain = desired trajectory divided by the "
             "model's DC gain; feedforward = optimal inverse (Eq. 8). Charge drive = DC-accurate grounded-load "
             "charge amplifier (Fig. 1(b)).", ""]
    if meta:
        lines += [f"- {k}: {v}" for k, v in meta.items()] + [""]
    if n < len(freqs) * len(paper.METHODS):
        lines += [f"**Incomplete: {n} of {len(freqs) * len(paper.METHODS)} runs finished.**", ""]
    lines += [markdown_table(table, freqs), ""]
    if hysteresis:
        lines += ["Hysteresis width at 10 Hz (DC-gain runs, output deviation at mid-range): "
                  + ", ".join(f"{d} {v:.2f} % (paper {paper.HYSTERESIS_10HZ_PERCENT[d]:g} %)"
                              for d, v in hysteresis.items()), ""]
    lines += ["## Fidelity to the paper", "", format_fidelity(fidelity, markdown=True), ""]
    path = Path(path)
    path.write_text("\n".join(lines))
    return path


def config_fingerprint(params_files: list, periods: int | None, settle_s: float) -> dict:
    """What a reusable run must match: parameter files' content and the measurement window."""
    from piezo_bringup.graph import default_params_file

    h = hashlib.sha256()
    names = []
    for p in [default_params_file()] + [Path(p) for p in params_files]:
        names.append(str(p))
        h.update(Path(p).read_bytes())
    return {"params_files": names, "params_sha256": h.hexdigest()[:16], "periods": int(periods) if periods else "auto",
            "settle_s": float(settle_s)}


# --------------------------------------------------------------------------- progress

class Progress:
    """tqdm bar on a terminal, plain flushed lines otherwise (CI logs)."""

    def __init__(self, total: int, desc: str, enabled_tty: bool | None = None):
        self.total, self.n = total, 0
        tty = sys.stdout.isatty() if enabled_tty is None else enabled_tty
        self.bar = None
        if tty:
            try:
                from tqdm import tqdm

                self.bar = tqdm(total=total, desc=desc, unit="run", dynamic_ncols=True)
            except ImportError:
                self.bar = None

    def set(self, text: str) -> None:
        if self.bar is not None:
            self.bar.set_postfix_str(text, refresh=True)

    def blocks(self, key: str):
        """run_experiment's progress callback (blocks measured) for the bar; None without a bar."""
        if self.bar is None:
            return None
        last = {"n": -1}

        def cb(n, total):
            if n != last["n"]:
                last["n"] = n
                self.bar.set_postfix_str(f"{key}: {n}/{total} blocks", refresh=True)
        return cb

    def done(self, line: str) -> None:
        self.n += 1
        if self.bar is not None:
            self.bar.write(line)
            self.bar.update(1)
        else:
            print(f"[{self.n}/{self.total}] {line}", flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


# --------------------------------------------------------------------------- the sweep

def _load_results(out: Path) -> dict:
    p = out / RESULTS_FILE
    if p.exists():
        try:
            return json.loads(p.read_text())
        except json.JSONDecodeError:
            print(f"warning: {p} is not valid JSON; ignoring it", file=sys.stderr)
    return {}


def _save_results(out: Path, data: dict) -> None:
    tmp = out / (RESULTS_FILE + ".tmp")
    tmp.write_text(json.dumps(data, indent=2))
    os.replace(tmp, out / RESULTS_FILE)


def _reusable(key, cfg, old: dict, fingerprint: dict):
    """A finished run from results.json, or recomputed from its bag, if it matches the config."""
    from piezo_bringup.runner import analyse_bag

    if old.get("config") != fingerprint:
        return None
    r = old.get("runs", {}).get(key)
    bag = Path(cfg.bag_dir)
    if r is not None and Path(r.get("bag", "")).exists():
        return r
    if (bag / "metadata.yaml").exists():
        try:
            r = analyse_bag(bag, cfg.frequency_hz, cfg.discard_periods, cfg.measured_periods, cfg.range_um)
        except Exception as exc:  # noqa: BLE001 - an unfinished bag: run again
            print(f"  {key}: bag {bag} not reusable ({exc}); running again", file=sys.stderr)
            return None
        drive, ff = paper.METHODS[key.rsplit("_", 1)[0]]
        r.update({"drive": drive, "feedforward": ff, "frequency_hz": cfg.frequency_hz, "bag": str(bag),
                  "reanalysed_from_bag": True})
        return r
    return None


def _code_version() -> dict:
    """Informational: the git commit and whether the work tree had local changes (not part of --resume's check)."""
    root = Path(__file__).resolve().parents[2]
    try:
        rev = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return {"git": rev or None, "modified_files": len(dirty.splitlines()) if dirty else 0}
    except (OSError, subprocess.SubprocessError):
        return {"git": None}


def sweep(out: Path, params_files: list, freqs, methods, periods: int | None, resume: bool, domain_id=None,
          settle_s: float = 0.3, retries: int = 1) -> dict:
    """Run (or reuse) every method x frequency; results.json is rewritten after each run.

    A run that fails (graph error, unreadable bag) is retried ``retries`` times, then left out
    (listed under ``failed``) and the sweep goes on. Returns the results.json content.
    KeyboardInterrupt propagates after the state is saved.
    """
    from piezo_bringup.runner import GraphSession, RunConfig, run_experiment

    out.mkdir(parents=True, exist_ok=True)
    fingerprint = config_fingerprint(params_files, periods, settle_s)
    old = _load_results(out) if resume else {}
    if resume and old and old.get("config") != fingerprint:
        print(f"note: {out / RESULTS_FILE} was made with other parameters or another measurement window "
              f"({old.get('config')}, now {fingerprint}); running everything again", file=sys.stderr)
    data = {"config": fingerprint, "runs": {}, "started": time.strftime("%Y-%m-%dT%H:%M:%S"),
            "code": _code_version()}
    if resume and old.get("config") == fingerprint:
        data["runs"] = {k: v for k, v in old.get("runs", {}).items()}
    jobs = [(m, f) for f in freqs for m in methods]
    progress = Progress(len(jobs), "table3")
    session = None
    data["reused"], data["ran"] = [], []
    try:
        for m, f in jobs:
            key = run_key(m, f)
            drive, ff = paper.METHODS[m]
            cfg = RunConfig(drive=drive, feedforward=ff, frequency_hz=float(f), periods=periods, settle_s=settle_s,
                            params_files=list(params_files), bag_dir=out / "bags" / key)
            r = _reusable(key, cfg, old, fingerprint) if resume else None
            if r is not None:
                data["runs"][key] = r
                data["reused"].append(key)
                progress.done(f"{key:<22} rms {r['rms_error_percent']:8.3f} %  (reused)")
                continue
            if session is None:
                session = GraphSession(domain_id)
            progress.set(key)
            t0 = time.monotonic()
            r = None
            for attempt in range(1, retries + 2):
                try:
                    r = run_experiment(cfg, session, log_dir=out / "logs" / key, progress=progress.blocks(key))
                    break
                except KeyboardInterrupt:
                    raise
                except Exception as exc:  # noqa: BLE001 - one bad run must not cost the sweep
                    msg = f"{type(exc).__name__}: {exc}"
                    print(f"  {key}: run {attempt} failed ({msg})"
                          + ("; retrying" if attempt <= retries else "; giving up on this cell"),
                          file=sys.stderr, flush=True)
                    data.setdefault("failures", []).append({"run": key, "attempt": attempt, "error": msg})
            if r is None:
                data.setdefault("failed", []).append(key)
                _save_results(out, data)
                progress.done(f"{key:<22} FAILED (see results.json 'failures' and {out / 'logs' / key})")
                continue
            if attempt > 1:
                r["attempts"] = attempt
            data["runs"][key] = r
            data["ran"].append(key)
            _save_results(out, data)
            theirs = (paper.table3_row(f) or {}).get(m)
            cmp = f"  paper {theirs:7.3f} %  x{r['rms_error_percent'] / theirs:5.2f}" if theirs else ""
            progress.done(f"{key:<22} rms {r['rms_error_percent']:8.3f} %{cmp}  ({time.monotonic() - t0:.1f} s)")
    finally:
        progress.close()
        _save_results(out, data)
        if session is not None:
            session.close()
    return data


def summarise(out: Path, data: dict, freqs, interrupted: bool = False, runtime_s: float | None = None) -> dict:
    """Write table3.csv / table3.md from results.json content; return the JSON summary."""
    runs = data.get("runs", {})
    table = table_from_runs(runs, freqs)
    hyst = hysteresis_from_runs(runs)
    fid = evaluate_fidelity(table, hyst)
    cfg = data.get("config", {})
    meta = {"params": ", ".join(Path(p).name for p in cfg.get("params_files", [])),
            "measured periods per run": cfg.get("periods"), "bags": str(out / "bags"),
            "runs finished": sum(len(v) for v in table.values())}
    csv_path = write_csv(out / "table3.csv", table, freqs)
    md_path = write_markdown(out / "table3.md", table, fid, freqs, meta=meta, hysteresis=hyst)
    return {"table3": table_rows(table, freqs), "fidelity": fid, "hysteresis_10hz_percent": hyst,
            "paper_table3": [dict({"f_hz": f}, **(paper.table3_row(f) or {})) for f in freqs],
            "reductions_75hz_percent": paper.reductions(table.get(75, {}), 75) if 75 in table else {},
            "interrupted": interrupted, "runtime_s": None if runtime_s is None else round(runtime_s, 1),
            "runs_ran": len(data.get("ran", [])), "runs_reused": len(data.get("reused", [])),
            "runs_failed": data.get("failed", []), "run_failures": data.get("failures", []),
            "files": {"csv": str(csv_path), "md": str(md_path), "results": str(out / RESULTS_FILE)},
            "out": str(out)}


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
    from piezo_bringup.experiment import params_path, print_json

    out = Path(args.out)
    freqs = _freqs(args)
    methods = tuple(args.methods) if args.methods else tuple(paper.METHODS)
    t0 = time.monotonic()
    interrupted = False
    try:
        data = sweep(out, params_path(args.params or "paper.yaml"), freqs, methods, args.periods, args.resume,
                     args.domain_id)
    except KeyboardInterrupt:
        interrupted = True
        data = _load_results(out)
    summary = summarise(out, data, freqs, interrupted, time.monotonic() - t0)
    table = {row["f_hz"]: {m: row[m] for m in paper.METHODS if row[m] is not None} for row in summary["table3"]}
    _print_table(table, freqs)
    if args.ilc and not interrupted:
        try:
            summary["ilc"] = _ilc_columns(out, params_path(args.params or "paper.yaml"), freqs, args)
        except KeyboardInterrupt:
            interrupted = True
        else:
            # The learned columns join Table 3 as the period-averaged (repeatable) rms error: the
            # position error learning acts on, with the sensor noise averaged out. The raw rms error,
            # which no method can take below the sensor noise (noise_floor_percent), sits beside it.
            for row in summary["table3"]:
                f = f"{row['f_hz']:g}"
                for col in ("voltage_ilc", "charge_ilc"):
                    rep = summary["ilc"]["repeatable"].get(f, {}).get(col)
                    raw = summary["ilc"]["table"].get(f, {}).get(col)
                    row[col] = None if rep is None else round(float(rep), 4)
                    row[f"{col}_raw"] = None if raw is None else round(float(raw), 4)
            cols = list(COLUMNS) + ["voltage_ilc", "charge_ilc", "voltage_ilc_raw", "charge_ilc_raw"]
            lines = [",".join(cols)] + [",".join("" if row.get(c) is None else f"{row[c]:g}" for c in cols)
                                        for row in summary["table3"]]
            Path(summary["files"]["csv"]).write_text("\n".join(lines) + "\n")
    print()
    print("fidelity to the paper:")
    print(format_fidelity(summary["fidelity"]))
    print(f"wrote {summary['files']['csv']}, {summary['files']['md']}, {summary['files']['results']}")
    if interrupted:
        print("interrupted; finished runs are kept (rerun with --resume to continue)", file=sys.stderr)
    print_json(summary)
    return 130 if interrupted else 0


def _ilc_columns(out: Path, params: list, freqs, args) -> dict:
    """``table3 --ilc``: the voltage_ilc and charge_ilc columns, written beside table3.csv."""
    from piezo_bringup import exp_learning

    def progress(key, r):
        print(f"  {key}: raw {r['final_raw_rms_percent']:.3f} %, "
              f"repeatable {r['final_repeatable_rms_percent']:.3f} %", flush=True)

    ilc = exp_learning.ilc_columns(out, params, freqs, args.ilc_iterations, domain_id=args.domain_id,
                                   resume=args.resume, progress=progress)
    floor = exp_learning.noise_floor_percent(params)
    cols = ("voltage_ilc", "charge_ilc")
    lines = ["f_hz," + ",".join(cols) + "," + ",".join(f"{c}_repeatable" for c in cols)]
    for f in freqs:
        raw, rep = ilc["table"].get(f, {}), ilc["repeatable"].get(f, {})
        lines.append(f"{f:g}," + ",".join(f"{raw.get(c, float('nan')):.4f}" for c in cols) + ","
                     + ",".join(f"{rep.get(c, float('nan')):.4f}" for c in cols))
    (out / "table3_ilc.csv").write_text("\n".join(lines) + "\n")
    print(f"iterative learning ({args.ilc_iterations} iterations at most), rms error in % of the range "
          f"(sensor noise floor {floor:.3f} %): raw / repeatable (period-averaged); the table3 columns are "
          "the repeatable ones")
    for f in freqs:
        raw, rep = ilc["table"].get(f, {}), ilc["repeatable"].get(f, {})
        print(f"{f:7g}" + "".join(f"{raw.get(c, float('nan')):10.3f} /{rep.get(c, float('nan')):7.3f}"
                                  f" (x{rep.get(c, float('nan')) / floor:.2f} floor)" for c in cols))
    return {"table": {f"{f:g}": ilc["table"].get(f, {}) for f in freqs},
            "repeatable": {f"{f:g}": ilc["repeatable"].get(f, {}) for f in freqs},
            "repeatable_over_floor": {f"{f:g}": {c: v / floor for c, v in ilc["repeatable"].get(f, {}).items()}
                                      for f in freqs} if floor else {},
            "iterations": ilc["iterations"], "noise_floor_percent": floor,
            "iterations_used": {k: r.get("iterations") for k, r in ilc["runs"].items()},
            "csv": str(out / "table3_ilc.csv")}


# --------------------------------------------------------------------------- report

def _frf_results(out: Path, params: list, domain_id=None) -> dict:
    """Fig. 2 data: ``{drive: {"csv": [paths], "png": [paths], "json": {...}}}``.

    Reuses ``OUT/frf_<drive>/frf_<drive>.csv`` when present; otherwise runs ``piezo-experiment frf``
    (``exp_characterise``'s own function if it is importable, else the command line in a subprocess).
    """
    import contextlib

    res: dict = {}
    try:
        from piezo_bringup import exp_characterise as ec
    except ModuleNotFoundError:
        ec = None
    for drive in ("voltage", "charge"):
        d = out / f"frf_{drive}"
        csv_path = d / f"frf_{drive}.csv"
        argv = ["frf", "--drive", drive, "--out", str(d)]
        if params:
            argv += ["--params", str(params[0])]
        if domain_id is not None:
            argv += ["--domain-id", str(domain_id)]
        stamp = d / "params_sha256.txt"  # which parameters the reusable FRF was measured with
        fp = config_fingerprint(params, 0, 0.0)["params_sha256"]
        if csv_path.exists() and (not stamp.exists() or stamp.read_text().strip() != fp):
            print(f"  {csv_path} was measured with other parameters; measuring again", flush=True)
            csv_path.unlink()
        if not csv_path.exists():
            d.mkdir(parents=True, exist_ok=True)
            print(f"  running piezo-experiment {' '.join(argv)} (Fig. 2), log in {d / 'frf.log'}", flush=True)
            if ec is not None and callable(getattr(ec, "cmd_frf", None)):
                from piezo_bringup.experiment import build_parser

                try:
                    with open(d / "frf.log", "w") as log, contextlib.redirect_stdout(log):
                        rc = ec.cmd_frf(build_parser().parse_args(argv))
                except KeyboardInterrupt:
                    raise
                except Exception as exc:  # noqa: BLE001 - report the failure in the report, keep going
                    rc = f"{type(exc).__name__}: {exc}"
            else:
                cmd = [sys.executable, "-m", "piezo_bringup.experiment"] + argv
                with open(d / "frf.log", "w") as log:
                    rc = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT).returncode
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


def cmd_report(args) -> int:
    from piezo_bringup import figures
    from piezo_bringup.experiment import params_path, print_json

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    params = params_path(args.params or "paper.yaml")
    freqs = paper.FREQUENCIES_HZ
    t0 = time.monotonic()
    try:
        data = sweep(out, params, freqs, tuple(paper.METHODS), args.periods, resume=True, domain_id=args.domain_id)
    except KeyboardInterrupt:
        summary = summarise(out, _load_results(out), freqs, True, time.monotonic() - t0)
        print("interrupted; finished runs are kept (rerun report to continue)", file=sys.stderr)
        print_json(summary)
        return 130
    summary = summarise(out, data, freqs, False, None)
    runs = data["runs"]
    frf = {} if args.no_frf else _frf_results(out, params, args.domain_id)
    figdir = out / "figures"
    pngs, notes = figures.report_figures(runs, frf, figdir)
    ilc_json = out / "ilc_results.json"
    if ilc_json.exists():  # table3 --ilc ran in this directory: add the error-versus-iteration figure
        from piezo_bringup import exp_learning

        pngs["ilc_error_vs_iteration"] = exp_learning.ilc_figure(json.loads(ilc_json.read_text())["runs"],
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


def register(sub, common) -> None:
    p = sub.add_parser("table3", help="Table 3: 4 methods x 11 frequencies, each through the graph, recorded")
    p.add_argument("--periods", type=int, default=None,
                   help="steady-state periods measured per run (default: the whole periods in 1 s, at least 3)")
    p.add_argument("--resume", action="store_true",
                   help="reuse finished runs from OUT/results.json or their bags (same params and periods only)")
    p.add_argument("--freqs", type=float, nargs="+", help="subset of frequencies [Hz] (default: Table 3's eleven)")
    p.add_argument("--methods", nargs="+", choices=list(paper.METHODS), help="subset of methods (default: all four)")
    p.add_argument("--ilc", action="store_true", help="add voltage_ilc and charge_ilc columns (iterative learning)")
    p.add_argument("--ilc-iterations", type=int, default=15, help="learning iterations per ILC cell")
    common(p)
    p.set_defaults(func=cmd_table3)

    p = sub.add_parser("report", help="report.md with Figs. 2-5, error vs frequency and Table 3 (reuses table3's runs)")
    p.add_argument("--periods", type=int, default=None, help="steady-state periods per run (must match table3's)")
    p.add_argument("--no-frf", action="store_true", help="skip Fig. 2 (the frequency-response runs)")
    common(p)
    p.set_defaults(func=cmd_report)

