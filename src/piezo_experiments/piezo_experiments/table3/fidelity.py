"""Fidelity of a Table 3 to the paper's: six criteria, each a rule over cells (pure).

Every criterion is one row of :data:`RULES`: a letter, the kind of check and the cells it looks at
for the paper's frequencies. The kinds:

- ``below``: each (f, method, versus) must have ours(method) < ours(versus) at f;
- ``lowest``: at each f, the method must be the lowest of the four;
- ``reduction``: at f, 1 - ours(method) / ours(versus) must reach a percentage;
- ``factor``: each cell within a factor of the paper's;
- ``hysteresis``: the 10 Hz DC-gain widths within a tolerance of the paper's.

A criterion passes when no cell fails and none is missing; with a missing cell it is ``None``
(not evaluable) unless some cell already fails.
"""

from __future__ import annotations

import json
import math

from piezo_experiments import paper
from piezo_experiments.table3.tables import ratio

__all__ = ["CRITERIA", "RULES", "evaluate_fidelity", "format_fidelity"]

FACTOR = 2.0              # (e): each cell within this factor of the paper's value
HYST_TOL = 0.15           # (f): +-15 % (relative) of the paper's 8.8 % / 1.5 %
RED_VS_DC_MIN = 90.0      # (d): integrated method vs voltage DC gain at 75 Hz, % reduction
RED_VS_FF_MIN = 25.0      # (d): integrated method vs voltage feedforward at 75 Hz, % reduction
INPUTS = ("dc", "ff")
DRIVES = ("voltage", "charge")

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

#: letter -> (kind, cells(freqs)); the cells of a rule for the paper's frequencies.
RULES = {
    "a": ("below", lambda freqs: [(f, f"charge_{i}", f"voltage_{i}", f"{f}Hz {i}")
                                  for f in (10, 25, 50) for i in INPUTS]),
    "b": ("below", lambda freqs: [(f, f"{d}_ff", f"{d}_dc", f"{f}Hz {d}") for f in freqs if f >= 50 for d in DRIVES]),
    "c": ("lowest", lambda freqs: [(f, "charge_ff", None, f"{f}Hz") for f in freqs]),
    "d": ("reduction", lambda freqs: [(75, "charge_ff", "voltage_dc", RED_VS_DC_MIN),
                                      (75, "charge_ff", "voltage_ff", RED_VS_FF_MIN)]),
    "e": ("factor", lambda freqs: [(f, m, None, f"{f}Hz {m}") for f in freqs for m in paper.METHODS]),
    "f": ("hysteresis", lambda freqs: list(paper.HYSTERESIS_10HZ_PERCENT.items())),
}


def _natural(label: str):
    """Sort key of '75Hz charge_dc'-style labels: by frequency, then the rest."""
    head, _, rest = label.partition("Hz")
    try:
        return (float(head), rest)
    except ValueError:
        return (math.inf, label)


def _below(cells, val, paper_table, hysteresis):
    failing, missing = [], []
    for f, m, versus, label in cells:
        a, b = val(f, m), val(f, versus)
        if a is None or b is None:
            missing.append(label)
        elif not a < b:
            failing.append({"f_hz": f, "method": m, "value": a, "versus": versus, "versus_value": b})
    return failing, missing, {}


def _lowest(cells, val, paper_table, hysteresis):
    failing, missing = [], []
    for f, m, _, label in cells:
        row = {k: val(f, k) for k in paper.METHODS}
        if any(v is None for v in row.values()):
            missing.append(label)
            continue
        beaten = {k: v for k, v in row.items() if k != m and v <= row[m]}
        if beaten:
            best = min(beaten, key=beaten.get)
            failing.append({"f_hz": f, "method": m, "value": row[m], "versus": best, "versus_value": beaten[best]})
    return failing, missing, {}


def _reduction(cells, val, paper_table, hysteresis):
    failing, missing, red, paper_red = [], [], {}, {}
    for f, m, versus, limit in cells:
        ours, ref = val(f, m), val(f, versus)
        row = paper_table.get(f)
        if row:
            cols = list(paper.METHODS)
            paper_red[versus] = round(100 * (1 - row[cols.index(m)] / row[cols.index(versus)]), 2)
        if ours is None or ref is None:
            missing.append(f"{f}Hz {versus}")
            continue
        r = 100.0 * (1.0 - ours / ref) if ref else float("nan")
        red[versus] = round(r, 2)
        if not r >= limit:
            failing.append({"f_hz": f, "method": m, "versus": versus, "reduction_percent": round(r, 2),
                            "required_percent": limit})
    return failing, missing, {"reduction_percent": red, "paper_reduction_percent": paper_red}


def _factor(cells, val, paper_table, hysteresis):
    failing, missing = [], []
    cols = list(paper.METHODS)
    for f, m, _, label in cells:
        ours = val(f, m)
        if ours is None:
            missing.append(label)
            continue
        theirs = paper_table[f][cols.index(m)]
        r = ratio(ours, theirs)
        if not (r is not None and 1.0 / FACTOR <= r <= FACTOR):
            failing.append({"f_hz": f, "method": m, "value": ours, "paper": theirs,
                            "ratio": None if r is None else round(r, 3)})
    return failing, missing, {}


def _hysteresis(cells, val, paper_table, hysteresis):
    failing, missing = [], []
    for drive, target in cells:
        h = hysteresis.get(drive)
        if h is None or (isinstance(h, float) and math.isnan(h)):
            missing.append(f"10Hz {drive}_dc")
            continue
        if not abs(h - target) <= HYST_TOL * target:
            failing.append({"f_hz": 10, "method": f"{drive}_dc", "hysteresis_width_percent": round(h, 3),
                            "paper": target, "allowed": [round(target * (1 - HYST_TOL), 3),
                                                         round(target * (1 + HYST_TOL), 3)]})
    return failing, missing, {"hysteresis_width_percent": {k: round(v, 3) for k, v in hysteresis.items()},
                              "paper_hysteresis_width_percent": dict(paper.HYSTERESIS_10HZ_PERCENT)}


CHECKS = {"below": _below, "lowest": _lowest, "reduction": _reduction, "factor": _factor, "hysteresis": _hysteresis}


def evaluate_fidelity(table: dict, hysteresis: dict | None = None, paper_table: dict | None = None) -> dict:
    """Evaluate the criteria of :data:`RULES` on ``table = {f: {method: rms %}}``.

    Returns ``{letter: {"criterion", "pass", "failing", "missing", ...}, "passed", "evaluated", "all_pass"}``.
    """
    paper_table = paper.TABLE3 if paper_table is None else paper_table
    hysteresis = hysteresis or {}
    freqs = sorted(paper_table)

    def val(f, m):
        return table.get(f, {}).get(m)

    out: dict = {}
    for letter, (kind, cells) in RULES.items():
        failing, missing, extra = CHECKS[kind](cells(freqs), val, paper_table, hysteresis)
        verdict = (not failing) if not missing else (False if failing else None)
        out[letter] = {"criterion": CRITERIA[letter], "pass": verdict, "failing": failing,
                       "missing": sorted(set(missing), key=_natural), **extra}
    out["passed"] = sum(1 for k in RULES if out[k]["pass"] is True)
    out["evaluated"] = sum(1 for k in RULES if out[k]["pass"] is not None)
    out["all_pass"] = all(out[k]["pass"] is True for k in RULES)
    return out


def _describe_failure(letter: str, item: dict) -> str:
    label = paper.METHOD_LABELS.get
    kind = RULES[letter][0]
    if kind in ("below", "lowest"):
        return (f"{item['f_hz']:g} Hz: {label(item['method'])} {item['value']:.3f} % is not below "
                f"{label(item['versus'])} {item['versus_value']:.3f} %")
    if kind == "reduction":
        return (f"{item['f_hz']:g} Hz: reduction versus {label(item['versus'])} {item['reduction_percent']:.1f} % < "
                f"{item['required_percent']:g} %")
    if kind == "factor":
        r = item["ratio"]
        return (f"{item['f_hz']:g} Hz {label(item['method'])}: {item['value']:.3f} % vs paper {item['paper']:.3f} % "
                f"(x{r:.2f})" if r is not None else f"{item['f_hz']:g} Hz {item['method']}: no ratio")
    if kind == "hysteresis":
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
