"""What ``piezo-experiment raster`` writes: one ``.gwy`` per image, a figure grid, the metrics table.

- :func:`write_run_images`: the open-loop and the measured-position image of one run, trace and
  retrace, each a Gwyddion file (:func:`~.gwy.write_gwy`, sizes in metres);
- :func:`figure_grid`: one PNG per kind of image, a panel per method (rows) and line rate and
  direction (columns), heights in nm on one colour scale (the grating's two levels);
- :func:`table_rows`, :func:`write_table`: the metrics as JSON (nested, as
  :func:`~.offline.method_grid` gives them) and CSV (one flat row per method and line rate);
- :func:`markdown_table`: the columns of docs/results.md's "Raster images" table.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402 - after the backend is chosen

from piezo_experiments.raster.gwy import write_gwy  # noqa: E402
from piezo_experiments.raster.images import DIRECTIONS  # noqa: E402

__all__ = ["IMAGE_KINDS", "KIND_LABELS", "figure_grid", "flatten", "markdown_table", "run_label", "table_rows",
           "write_run_images", "write_table"]

#: The images a microscope would show (the truth is only their reference).
IMAGE_KINDS = ("open_loop", "measured")
KIND_LABELS = {"open_loop": "open loop", "measured": "measured-position reconstruction"}
UM_TO_NM = 1e3


def run_label(method: str, line_rate_hz: float) -> str:
    """``charge_ff_75Hz``: names a run's files."""
    return f"{method}_{line_rate_hz:g}Hz"


def write_run_images(folder, method: str, line_rate_hz: float, images: dict, metadata: dict | None = None) -> list:
    """``FOLDER/<method>_<rate>Hz_<kind>_<direction>.gwy`` for every image a microscope shows; the paths."""
    paths = []
    for kind in IMAGE_KINDS:
        for d in DIRECTIONS:
            title = f"{method} {line_rate_hz:g} Hz {KIND_LABELS[kind]} {d}"
            path = Path(folder) / f"{run_label(method, line_rate_hz)}_{kind}_{d}.gwy"
            paths.append(write_gwy(path, [(title, images[(kind, d)])],
                                   {"method": method, "line_rate_hz": f"{line_rate_hz:g}", **(metadata or {})}))
    return paths


def figure_grid(path, kind: str, images: dict, methods: dict, line_rates, levels_um) -> Path:
    """One PNG of ``kind`` images: rows ``methods`` ({key: label}), columns line rate x (trace, retrace).

    ``images`` is ``{(method, line_rate_hz): {(kind, direction): Image}}``; ``levels_um`` the
    grating's (low, high) heights: the colour scale, so every panel reads the same.
    """
    rates = list(line_rates)
    cols = [(f, d) for f in rates for d in DIRECTIONS]
    fig, axes = plt.subplots(len(methods), len(cols), figsize=(2.1 * len(cols) + 0.8, 2.1 * len(methods) + 0.6),
                             squeeze=False, sharex=True, sharey=True)
    lo, hi = (UM_TO_NM * v for v in levels_um)
    pad = 0.25 * (hi - lo)
    shown = None
    for r, (method, label) in enumerate(methods.items()):
        for c, (f, d) in enumerate(cols):
            ax = axes[r][c]
            image = images[(method, f)][(kind, d)]
            (x0, y0), (w, h) = image.corner_um, image.size_um
            shown = ax.imshow(UM_TO_NM * image.height_um, origin="lower", extent=(x0, x0 + w, y0, y0 + h),
                              vmin=lo - pad, vmax=hi + pad, cmap="viridis", interpolation="nearest")
            if r == 0:
                ax.set_title(f"{f:g} Hz, {d}", fontsize=9)
            if c == 0:
                ax.set_ylabel(f"{label}\ny [um]", fontsize=8)
            if r == len(methods) - 1:
                ax.set_xlabel("x [um]", fontsize=8)
            ax.tick_params(labelsize=7)
    fig.suptitle(f"Raster images, {KIND_LABELS[kind]} (through the node graph)", fontsize=10)
    fig.colorbar(shown, ax=axes, shrink=0.6, label="height [nm]")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90, bbox_inches="tight")
    plt.close(fig)
    return path


def flatten(row: dict, prefix: str = "") -> dict:
    """Nested dicts to one level, keys joined with ``_`` (``open_loop_trace_linearity_x_percent``)."""
    out = {}
    for key, value in row.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, name + "_"))
        else:
            out[name] = value
    return out


def table_rows(rows: list[dict]) -> list[dict]:
    """The CSV rows: every number of each result row, flat (the graph's facts left out but wall time)."""
    out = []
    for row in rows:
        flat = {k: v for k, v in row.items() if k not in ("graph", "offline_difference")}
        flat = flatten(flat)
        flat["wall_time_s"] = row.get("graph", {}).get("wall_time_s")
        out.append(flat)
    return out


def _json_safe(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_safe(v) for v in value]
    return value


def write_table(folder, rows: list[dict], summary: dict | None = None) -> tuple[Path, Path]:
    """``metrics.json`` (``{'summary', 'rows'}``, NaN as null) and ``metrics.csv`` (NaN empty) in ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    json_path = folder / "metrics.json"
    json_path.write_text(json.dumps(_json_safe({"summary": summary or {}, "rows": rows}), indent=2, default=str))
    flat = table_rows(rows)
    columns = list(dict.fromkeys(k for r in flat for k in r))
    csv_path = folder / "metrics.csv"
    with open(csv_path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns)
        writer.writeheader()
        for r in flat:
            writer.writerow({k: ("" if isinstance(v, float) and not math.isfinite(v) else v) for k, v in r.items()})
    return json_path, csv_path


def _linearity(m: dict) -> str:
    """An image's x linearity as docs/results.md shows it: † folded, >= with an edge lost (a lower bound)."""
    value = m["linearity_x_percent"]
    if not math.isfinite(value):
        return "n/a"
    mark = ("† " if m["folded_x"] else "") + (">= " if m["edges_x"] < m["edges_x_truth"] else "")
    return f"{mark}{value:.2f}"


def markdown_table(rows: list[dict], labels: dict) -> str:
    """The rows as docs/results.md's "Raster images" table (trace images; trace-retrace from both)."""
    lines = ["| line rate | method | open-loop linearity x [%] | pitch error x [%] | linearity y [%] | "
             "trace-retrace [nm] | rms height error [nm] | reconstructed linearity x [%] |",
             "|---|---|---|---|---|---|---|---|"]
    for row in rows:
        o, m = row["open_loop"], row["measured"]
        t = o["trace"]
        lines.append(f"| {row['line_rate_hz']:g} Hz | {labels.get(row['method'], row['method'])} | {_linearity(t)} | "
                     f"{t['pitch_error_x_percent']:.2f} | {t['linearity_y_percent']:.2f} | "
                     f"{o['trace_retrace_offset_nm']:.0f} | {t['rms_height_error_nm']:.1f} | "
                     f"{m['trace']['linearity_x_percent']:.3f} |")
    return "\n".join(lines)
