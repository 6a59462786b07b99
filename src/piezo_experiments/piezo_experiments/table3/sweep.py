"""Running (or reusing) the runs of Table 3; ``results.json`` is rewritten after every run."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from piezo_bringup.analysis import analyse_bag
from piezo_bringup.graph_run import GraphSession
from piezo_bringup.launcher import GraphRunning

from piezo_experiments import paper
from piezo_experiments.records import Progress, code_version, config_fingerprint, load_json, save_json
from piezo_experiments.runner import RunConfig, run_experiment
from piezo_experiments.table3.fidelity import evaluate_fidelity, format_fidelity
from piezo_experiments.table3.tables import (
    hysteresis_from_runs,
    markdown_table,
    run_key,
    table_from_runs,
    table_rows,
    write_csv,
)

__all__ = ["RESULTS_FILE", "summarise", "sweep", "write_markdown"]

RESULTS_FILE = "results.json"


def _reusable(key, cfg, old: dict, fingerprint: dict):
    """A finished run from results.json, or recomputed from its bag, if it matches the config."""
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


def sweep(out: Path, params_files: list, freqs, methods, periods: int | None, resume: bool, domain_id=None,
          settle_s: float = 0.3, retries: int = 1, hardware: str = "sim", namespace: str = "/piezo") -> dict:
    """Run (or reuse) every method x frequency; results.json is rewritten after each run.

    A run that fails (graph error, unreadable bag) is retried ``retries`` times, then left out
    (listed under ``failed``) and the sweep goes on. Returns the results.json content.
    KeyboardInterrupt propagates after the state is saved.
    """
    out.mkdir(parents=True, exist_ok=True)
    fingerprint = config_fingerprint(params_files, periods, settle_s)
    old = load_json(out / RESULTS_FILE) if resume else {}
    if resume and old and old.get("config") != fingerprint:
        print(f"note: {out / RESULTS_FILE} was made with other parameters or another measurement window "
              f"({old.get('config')}, now {fingerprint}); running everything again", file=sys.stderr)
    data = {"config": fingerprint, "runs": {}, "started": time.strftime("%Y-%m-%dT%H:%M:%S"),
            "code": code_version()}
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
                            params_files=list(params_files), bag_dir=out / "bags" / key, hardware=hardware)
            r = _reusable(key, cfg, old, fingerprint) if resume else None
            if r is not None:
                data["runs"][key] = r
                data["reused"].append(key)
                progress.done(f"{key:<22} rms {r['rms_error_percent']:8.3f} %  (reused)")
                continue
            if session is None:
                session = GraphSession(domain_id, namespace)
            progress.set(key)
            t0 = time.monotonic()
            r = None
            for attempt in range(1, retries + 2):
                try:
                    r = run_experiment(cfg, session, namespace=namespace, log_dir=out / "logs" / key,
                                       progress=progress.blocks(key))
                    break
                except (KeyboardInterrupt, GraphRunning):
                    raise
                except Exception as exc:  # noqa: BLE001 - one bad run must not cost the sweep
                    msg = f"{type(exc).__name__}: {exc}"
                    print(f"  {key}: run {attempt} failed ({msg})"
                          + ("; retrying" if attempt <= retries else "; giving up on this cell"),
                          file=sys.stderr, flush=True)
                    data.setdefault("failures", []).append({"run": key, "attempt": attempt, "error": msg})
            if r is None:
                data.setdefault("failed", []).append(key)
                save_json(out / RESULTS_FILE, data)
                progress.done(f"{key:<22} FAILED (see results.json 'failures' and {out / 'logs' / key})")
                continue
            if attempt > 1:
                r["attempts"] = attempt
            data["runs"][key] = r
            data["ran"].append(key)
            save_json(out / RESULTS_FILE, data)
            theirs = (paper.table3_row(f) or {}).get(m)
            cmp = f"  paper {theirs:7.3f} %  x{r['rms_error_percent'] / theirs:5.2f}" if theirs else ""
            progress.done(f"{key:<22} rms {r['rms_error_percent']:8.3f} %{cmp}  ({time.monotonic() - t0:.1f} s)")
    finally:
        progress.close()
        save_json(out / RESULTS_FILE, data)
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
    csv_path = write_csv(out / "table3.csv", table_rows(table, freqs))
    md_path = write_markdown(out / "table3.md", table, fid, freqs, meta=meta, hysteresis=hyst)
    return {"table3": table_rows(table, freqs), "fidelity": fid, "hysteresis_10hz_percent": hyst,
            "paper_table3": [dict({"f_hz": f}, **(paper.table3_row(f) or {})) for f in freqs],
            "reductions_75hz_percent": paper.reductions(table.get(75, {}), 75) if 75 in table else {},
            "interrupted": interrupted, "runtime_s": None if runtime_s is None else round(runtime_s, 1),
            "runs_ran": len(data.get("ran", [])), "runs_reused": len(data.get("reused", [])),
            "runs_failed": data.get("failed", []), "run_failures": data.get("failures", []),
            "files": {"csv": str(csv_path), "md": str(md_path), "results": str(out / RESULTS_FILE)},
            "out": str(out)}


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
