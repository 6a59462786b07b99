"""Table 3 from the runs, and its CSV and Markdown (pure: plain dicts in, text out)."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

from piezo_experiments import paper

__all__ = ["COLUMNS", "ILC_COLUMNS", "hysteresis_from_runs", "markdown_table", "ratio", "run_key", "table_from_runs",
           "table_rows", "write_csv"]

COLUMNS = ("f_hz",) + tuple(paper.METHODS)
#: Columns of ``table3 --ilc``: the repeatable (period-averaged) error, and the raw error beside it. A
#: column name means one statistic in every file (table3.csv, table3_ilc.csv, the JSON line).
ILC_COLUMNS = ("voltage_ilc_repeatable", "charge_ilc_repeatable", "voltage_ilc_raw", "charge_ilc_raw")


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


def write_csv(path: Path, rows: list[dict], columns=COLUMNS) -> Path:
    """A CSV of ``rows`` with ``columns`` (blank where a value is missing); f_hz written with %g."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for row in rows:
        cells = []
        for c in columns:
            v = row.get(c)
            cells.append("" if v is None or (isinstance(v, float) and math.isnan(v)) else
                         f"{v:g}" if c == "f_hz" else f"{v:.4f}")
        w.writerow(cells)
    path = Path(path)
    path.write_text(buf.getvalue())
    return path


def ratio(ours, theirs):
    return ours / theirs if ours is not None and theirs else None


def markdown_table(table: dict, freqs=paper.FREQUENCIES_HZ, paper_table: dict | None = None) -> str:
    """Table 3 as Markdown: each cell ``ours (paper, xratio)``."""
    paper_table = paper.TABLE3 if paper_table is None else paper_table
    head = "| f (Hz) | " + " | ".join(paper.METHOD_LABELS[m] for m in paper.METHODS) + " |"
    lines = [head, "|" + "---:|" * (1 + len(paper.METHODS))]
    for f in freqs:
        cells = []
        for m, theirs in zip(paper.METHODS, paper_table.get(f, (None,) * 4)):
            ours = table.get(f, {}).get(m)
            r = ratio(ours, theirs)
            if ours is None:
                cells.append(f"- ({theirs:.3f})" if theirs else "-")
            else:
                cells.append(f"{ours:.3f} ({theirs:.3f}, x{r:.2f})" if r is not None else f"{ours:.3f}")
        lines.append(f"| {f:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
