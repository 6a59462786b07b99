"""``piezo-experiment raster``: raster images of a grating through the node graph, four methods x line rates.

Each run (:func:`~piezo_experiments.raster.scan_graph.run_raster_graph`) starts the two axes'
chains and probe_sim as processes, records desired, measured and true position of both axes and
the topography in a bag, and images one frame from the bag with the offline code's functions
(:func:`~piezo_experiments.raster.offline.run_metrics`). Written in ``--out``:

- ``bags/<method>_<rate>Hz/``: the recording of each run;
- ``gwy/<method>_<rate>Hz_<open_loop|measured>_<trace|retrace>.gwy``: every image (Gwyddion);
- ``raster_open_loop.png``, ``raster_measured.png``: the images, methods x line rates;
- ``metrics.json``, ``metrics.csv``: the metrics of every run (and ``logs/``).

``--quick``: 75 Hz only. ``--compare-offline`` also runs each configuration through the offline
chain (:func:`~piezo_experiments.raster.offline.method_grid`'s core) and reports the largest
difference of any metric (0 expected: the same cores on the same samples). ``--hardware daq`` is
refused (exit 2): the DAQ driver has no height channel yet.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

from piezo_bringup.graph import check_overrides
from piezo_bringup.graph_run import GraphSession
from piezo_model.builders.probe import sample_from_params
from piezo_model.parameters import parse_overrides, resolve
from piezo_model.sample import Grating

from piezo_experiments import paper
from piezo_experiments.common import params_path, print_json
from piezo_experiments.raster.offline import raster_images, run_metrics, run_raster
from piezo_experiments.raster.outputs import (
    IMAGE_KINDS,
    figure_grid,
    markdown_table,
    run_label,
    write_run_images,
    write_table,
)
from piezo_experiments.raster.recorded import PROBE_NAMESPACE
from piezo_experiments.raster.scan_graph import raster_files, raster_scan, run_raster_graph, scan_overrides

__all__ = ["LINE_RATES_HZ", "QUICK_LINE_RATES_HZ", "cmd_raster", "metric_difference", "register"]

LINE_RATES_HZ = (10.0, 25.0, 75.0, 150.0)
QUICK_LINE_RATES_HZ = (75.0,)
#: docs/results.md's names of the methods.
LABELS = {"voltage_dc": "voltage, DC gain", "voltage_ff": "voltage, optimal", "charge_dc": "charge, DC gain",
          "charge_ff": "charge, optimal"}
EXIT_BAD_ARGUMENTS = 2


def metric_difference(a, b) -> float:
    """The largest |a - b| over the numbers of two nested metric dicts.

    NaN (or None, how JSON stores it) against NaN counts as 0, against a number as inf; so do
    differing keys, flags and strings.
    """
    if isinstance(a, dict):
        if set(a) != set(b):
            return math.inf
        return max((metric_difference(a[k], b[k]) for k in a), default=0.0)
    if isinstance(a, bool) or isinstance(b, bool) or isinstance(a, str):
        return 0.0 if a == b else math.inf
    fa, fb = (math.nan if v is None else float(v) for v in (a, b))
    if math.isnan(fa) or math.isnan(fb):
        return 0.0 if math.isnan(fa) and math.isnan(fb) else math.inf
    return abs(fa - fb)


def _line_rates(text: str) -> list[float]:
    try:
        rates = [float(v) for v in text.replace(",", " ").split()]
    except ValueError:
        raise SystemExit(f"piezo-experiment raster: --line-rates {text!r}: expected numbers, e.g. 10,25,75,150") \
            from None
    if not rates:
        raise SystemExit("piezo-experiment raster: --line-rates is empty")
    return rates


def _refuse(message: str) -> int:
    print(f"piezo-experiment raster: {message}", file=sys.stderr, flush=True)
    return EXIT_BAD_ARGUMENTS


def cmd_raster(args) -> int:
    if args.hardware == "daq":
        return _refuse("--hardware daq: the DAQ driver has no height channel yet (the topography comes from "
                       "probe_sim, which reads the simulated tubes' true position); use --hardware sim")
    rates = list(QUICK_LINE_RATES_HZ) if args.quick else _line_rates(args.line_rates)
    methods = {k: paper.METHODS[k] for k in (args.methods.split(",") if args.methods else paper.METHODS)
               if k in paper.METHODS}
    unknown = sorted(set((args.methods or "").split(",")) - set(paper.METHODS) - {""})
    if unknown or not methods:
        return _refuse(f"--methods: unknown {unknown}; choose from {', '.join(paper.METHODS)}")
    user_files = params_path(args.params or "paper.yaml")
    files = raster_files(user_files)
    try:
        overrides = parse_overrides(args.param)
        check_overrides(overrides)
        sample = sample_from_params(resolve("probe_sim", PROBE_NAMESPACE, files, overrides=overrides.get("probe_sim")))
        scans = {f: raster_scan(files, _with_scan(overrides, f, args.lines)) for f in rates}
    except ValueError as exc:
        return _refuse(str(exc))
    if not isinstance(sample, Grating):
        return _refuse(f"the metrics need a grating sample (probe_sim sample: grating), got {type(sample).__name__}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    rows, images = [], {}
    with GraphSession(args.domain_id) as session:
        for f in rates:
            for key, (drive, feedforward) in methods.items():
                label = run_label(key, f)
                run, facts = run_raster_graph(session, drive, feedforward, files, _with_scan(overrides, f, args.lines),
                                              out / "bags" / label, log_dir=out / "logs" / label)
                images[(key, f)] = raster_images(run, sample)
                row = {"method": key, "scan": f"{f:g}Hz", "line_rate_hz": f, "drive": drive,
                       "feedforward": feedforward, **run_metrics(run, sample, images[(key, f)]), "graph": facts}
                if args.compare_offline:
                    offline = run_metrics(run_raster(scans[f], sample, drive, feedforward, files[1:],
                                                     _chain(overrides, f, args.lines)), sample)
                    row["offline_difference"] = metric_difference({k: row[k] for k in offline}, offline)
                rows.append(row)
                paths = write_run_images(out / "gwy", key, f, images[(key, f)], {"drive": drive,
                                                                                  "feedforward": feedforward})
                t, m = row["open_loop"]["trace"], row["measured"]["trace"]
                print(f"  {f:6g} Hz  {paper.METHOD_LABELS[key]:<28} open-loop linearity x "
                      f"{t['linearity_x_percent']:6.2f} %, reconstructed {m['linearity_x_percent']:6.3f} %"
                      f"  (graph {facts['wall_time_s']:.1f} s, {len(paths)} .gwy"
                      + (f", offline difference {row['offline_difference']:.3g}" if args.compare_offline else "")
                      + ")", flush=True)
    pngs = {kind: str(figure_grid(out / f"raster_{kind}.png", kind, images, {k: LABELS[k] for k in methods}, rates,
                                  sample.levels_um)) for kind in IMAGE_KINDS}
    summary = {"line_rates_hz": rates, "methods": list(methods), "lines": next(iter(scans.values())).lines,
               "pixels_per_line": next(iter(scans.values())).pixels_per_line, "params": [str(p) for p in files],
               "figures": pngs, "wall_time_s": round(time.monotonic() - t0, 2), "out": str(out)}
    if args.compare_offline:
        summary["max_offline_difference"] = max(r["offline_difference"] for r in rows)
    json_path, csv_path = write_table(out, rows, summary)
    summary.update({"metrics_json": str(json_path), "metrics_csv": str(csv_path)})
    print()
    print(markdown_table(rows, LABELS))
    print_json(summary)
    return 1 if args.compare_offline and summary["max_offline_difference"] > 0 else 0


def _with_scan(overrides: dict, line_rate_hz: float, lines: int | None) -> dict:
    """The run's overrides: the user's, and the raster's line rate (and lines) on both generators."""
    scan = scan_overrides(line_rate_hz, lines)["trajectory_generator"]
    return {**overrides, "trajectory_generator": {**overrides.get("trajectory_generator", {}), **scan}}


def _chain(overrides: dict, line_rate_hz: float, lines: int | None) -> dict:
    """The overrides the offline chain takes (its trajectory is the scan itself; probe_sim is no chain node)."""
    return {k: v for k, v in _with_scan(overrides, line_rate_hz, lines).items() if k != "probe_sim"}


def register(sub) -> None:
    p = sub.add_parser("raster", help="raster images of a grating through the graph: four methods x line rates")
    p.add_argument("--line-rates", default=",".join(f"{f:g}" for f in LINE_RATES_HZ),
                   help="line rates [Hz], comma separated (default 10,25,75,150)")
    p.add_argument("--quick", action="store_true", help="75 Hz only (four methods)")
    p.add_argument("--methods", default="", help=f"comma separated, of {', '.join(paper.METHODS)} (default all)")
    p.add_argument("--lines", type=int, default=None, help="image lines (default config/raster.yaml's, 128)")
    p.add_argument("--params", help="ROS 2 parameters YAML after params.yaml and raster.yaml (default paper.yaml)")
    p.add_argument("-p", "--param", action="append", metavar="NODE.PARAM:=VALUE",
                   help="a node's parameter, on both axes' chains (probe_sim.*: probe_sim's)")
    p.add_argument("--out", default="out/raster", help="output directory")
    p.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID for the runs' graphs")
    p.add_argument("--hardware", choices=("sim", "daq"), default="sim",
                   help="sim: amplifier and tube_sim per axis, probe_sim; daq: not available yet (no height channel)")
    p.add_argument("--compare-offline", action="store_true",
                   help="also run each configuration offline and report the largest metric difference")
    p.set_defaults(func=cmd_raster)
