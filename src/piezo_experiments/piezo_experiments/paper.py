"""The paper's published numbers, for side-by-side comparison (Table 3, Figs. 4-5)."""

from __future__ import annotations

__all__ = ["FREQUENCIES_HZ", "HYSTERESIS_10HZ_PERCENT", "METHODS", "METHOD_LABELS", "TABLE3", "comparison_rows",
           "format_comparison", "reductions", "table3_row"]

# Table 3: rms error in % of the 4 um operating range.
TABLE3 = {
    10: (3.009, 2.695, 1.038, 0.996),
    25: (3.446, 2.367, 1.988, 0.877),
    50: (4.958, 2.165, 3.960, 1.119),
    75: (24.642, 2.276, 22.407, 1.557),
    100: (13.599, 3.344, 13.735, 2.909),
    125: (16.443, 3.719, 17.158, 3.136),
    150: (30.565, 4.155, 32.104, 3.698),
    175: (48.838, 5.924, 53.749, 4.823),
    200: (137.480, 5.301, 138.672, 4.714),
    225: (138.698, 6.432, 132.151, 5.825),
    250: (84.519, 13.408, 77.950, 12.168),
}
FREQUENCIES_HZ = tuple(TABLE3)
# Column key -> (drive, feedforward) of piezo-experiment.
METHODS = {"voltage_dc": ("voltage", "dc"), "voltage_ff": ("voltage", "optimal"),
           "charge_dc": ("charge", "dc"), "charge_ff": ("charge", "optimal")}
METHOD_LABELS = {"voltage_dc": "voltage drive, DC gain", "voltage_ff": "voltage drive, feedforward",
                 "charge_dc": "charge drive, DC gain", "charge_ff": "charge drive, feedforward"}
# Sec. 3.3.1 (Fig. 4) and 3.3.2-3 (Fig. 5): hysteresis width in % of range.
HYSTERESIS_10HZ_PERCENT = {"voltage": 8.8, "charge": 1.5}
HYSTERESIS_75HZ_FF_PERCENT = {"voltage": 5.8, "charge": 3.0}


def table3_row(f_hz: float) -> dict | None:
    """The paper's four values at ``f_hz`` keyed like METHODS, or None off the table."""
    row = TABLE3.get(int(f_hz)) if float(f_hz).is_integer() else None
    return dict(zip(METHODS, row)) if row else None


def comparison_rows(f_hz: float, ours: dict) -> list[tuple[str, float, float | None]]:
    paper_row = table3_row(f_hz) or {}
    return [(k, ours[k], paper_row.get(k)) for k in METHODS if k in ours]


def reductions(results: dict, f_hz: float) -> dict:
    """Error reductions of the integrated method (charge + feedforward), ours and the paper's (Sec. 3.3.3)."""
    def red(a, b):
        return round(100 * (1 - b / a), 2) if a else None

    ours = {k: (r["rms_error_percent"] if isinstance(r, dict) else r) for k, r in results.items()}
    out = {}
    p = table3_row(f_hz)
    if "charge_ff" in ours:
        for ref in ("voltage_dc", "voltage_ff"):
            if ref in ours:
                out[f"charge_ff_vs_{ref}"] = red(ours[ref], ours["charge_ff"])
                if p:
                    out[f"paper_charge_ff_vs_{ref}"] = red(p[ref], p["charge_ff"])
    return out


def format_comparison(f_hz: float, rows) -> str:
    lines = [f"rms tracking error at {f_hz:g} Hz, % of the 4 um range", f"  {'method':<28}{'ours':>9}{'paper':>9}"
             f"{'ours/paper':>12}"]
    for key, ours, theirs in rows:
        ratio = f"{ours / theirs:12.2f}" if theirs else f"{'':>12}"
        paper_s = f"{theirs:9.3f}" if theirs else f"{'-':>9}"
        lines.append(f"  {METHOD_LABELS[key]:<28}{ours:9.3f}{paper_s}{ratio}")
    red = reductions(dict(rows_to_dict(rows)), f_hz)
    if "charge_ff_vs_voltage_dc" in red:
        lines.append(f"  integrated method vs voltage DC gain: -{red['charge_ff_vs_voltage_dc']:.1f} % "
                     f"(paper -{red.get('paper_charge_ff_vs_voltage_dc', float('nan')):.1f} %)")
    if "charge_ff_vs_voltage_ff" in red:
        lines.append(f"  integrated method vs voltage feedforward: -{red['charge_ff_vs_voltage_ff']:.1f} % "
                     f"(paper -{red.get('paper_charge_ff_vs_voltage_ff', float('nan')):.1f} %)")
    return "\n".join(lines)


def rows_to_dict(rows) -> dict:
    return {k: v for k, v, _ in rows}
