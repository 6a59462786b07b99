"""``piezo-experiment raster``: raster images of a grating through the node graph, four methods x line rates.

Each run (:func:`~piezo_experiments.raster.scan_graph.run_raster_graph`) starts the two axes'
chains and probe_sim as processes, records desired, measured and true position of both axes and
the topography in a bag, and images one frame from the bag with the offline code's functions
(:func:`~piezo_experiments.raster.offline.run_metrics`). Written in ``--out``:

- ``bags/<method>_<rate>Hz/``: the recording of each run;
- ``gwy/<method>_<rate>Hz_<open_loop|measured>_<trace|retrace>.gwy``: every image (Gwyddion);
- ``raster_open_loop.png``, ``raster_measured.png``: the images, methods x line rates;
- ``metrics.json``, ``metrics.csv``: the metrics of every run (and ``logs/``).

``--jobs N`` (default 2): N graphs in flight, at most :data:`MAX_BOOTS` booting at once
(:func:`~piezo_experiments.overlap.overlapped`): while a run streams, stops and is imaged, the next
one's processes start. The first runs in
``--domain-id``, the others each on a free leased domain id, so they never see each other; the
numbers are those of the runs one after another (batch mode).

``--quick``: 75 Hz only. ``--compare-offline`` also runs each configuration through the offline
chain (:func:`~piezo_experiments.raster.offline.method_grid`'s core) and reports the largest
difference of any metric (0 expected: the same cores on the same samples).

``--hardware daq``: both axes and the height through ``daq_driver`` and a ``daq_emulator`` with two
tubes and the grating (:mod:`~piezo_experiments.raster.scan_graph`), at the card's 62.5 kS/s, 64 x 64
pixels (piezo_daq's ``raster_two_axes.yaml``). A requested line rate that is no whole multiple of 4
samples there becomes the nearest that is (:func:`~piezo_experiments.raster.recorded.nearest_line_rate_hz`:
75 Hz -> 75.12 Hz), said on stderr and in each row (``requested_line_rate_hz``). The images and their
metrics are formed as with sim (height and measured positions); the path linearity, which needs the
tip's true path, is the measured path's there (``path_from``). ``--compare-sim`` also runs each
configuration through the simulated graph with the same files (so the same rate, raster and seeds)
and reports, per row, the relative difference of the table's metrics and the path linearity
(:data:`COMPARED`, ``sim_relative_difference``; the simulator's path linearity then from its measured
path too; values below :data:`FLOOR_STEPS` converter steps compared to those); exit 1 if one exceeds
:data:`SIM_TOLERANCE` (5 %).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import sys
import time
from pathlib import Path

from piezo_bringup.graph import check_overrides
from piezo_bringup.graph_run import GraphSession, experiment_domain_id
from piezo_bringup.launcher import GraphError
from piezo_model.builders.probe import sample_from_params
from piezo_model.parameters import parse_overrides, resolve
from piezo_model.sample import Grating
from piezo_waveform.claim import lease_domain_id

from piezo_experiments import paper
from piezo_experiments.common import params_path, print_json
from piezo_experiments.overlap import overlapped
from piezo_experiments.raster.offline import raster_images, run_metrics, run_raster
from piezo_experiments.raster.outputs import (
    IMAGE_KINDS,
    figure_grid,
    markdown_table,
    run_label,
    write_run_images,
    write_table,
)
from piezo_experiments.raster.recorded import AXIS_NAMESPACES, PROBE_NAMESPACE, nearest_line_rate_hz
from piezo_experiments.raster.scan_graph import raster_files, raster_scan, run_raster_graph, scan_overrides

__all__ = ["LINE_RATES_HZ", "QUICK_LINE_RATES_HZ", "SIM_TOLERANCE", "cmd_raster", "metric_difference", "register",
           "relative_differences"]

LINE_RATES_HZ = (10.0, 25.0, 75.0, 150.0)
QUICK_LINE_RATES_HZ = (75.0,)
#: docs/results.md's names of the methods.
LABELS = {"voltage_dc": "voltage, DC gain", "voltage_ff": "voltage, optimal", "charge_dc": "charge, DC gain",
          "charge_ff": "charge, optimal"}
EXIT_BAD_ARGUMENTS = 2
#: Graphs booting at once (one per core here): more only slows each boot down (measured: 3 at once
#: made --quick 70 s, against 53-56 s with 2).
MAX_BOOTS = 2
#: ``--compare-sim``: the largest relative difference of a metric, DAQ against simulator.
SIM_TOLERANCE = 0.05
#: The metrics ``--compare-sim`` compares, ``(kind, direction, name)``: docs/results.md's table (trace
#: images) and the path linearity (the measured path's on both sides).
COMPARED = (("open_loop", "trace", "linearity_x_percent"), ("open_loop", "trace", "pitch_error_x_percent"),
            ("open_loop", "trace", "linearity_y_percent"), ("open_loop", None, "trace_retrace_offset_nm"),
            ("open_loop", "trace", "rms_height_error_nm"), ("measured", "trace", "linearity_x_percent"),
            ("measured", "trace", "rms_height_error_nm"), (None, None, "path_linearity_x_percent"),
            (None, None, "path_linearity_y_percent"))
#: The card's converters (16 bits over +-ai_range_v).
ADC_BITS = 16
#: Below this many converter steps a metric is compared to the steps, not to its own value: a value that
#: is 0 in simulation and one step on the card (the card quantises, the ideal path does not) is then 5 %.
FLOOR_STEPS = 20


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


def relative_differences(row: dict, reference: dict, floor_percent: float = 0.0, floor_nm: float = 0.0) -> dict:
    """``{metric: |row - reference| / max(|reference|, floor)}`` over :data:`COMPARED` (``kind.direction.name``).

    ``floor_percent`` (metrics in % of the scan) and ``floor_nm`` (in nm) are the smallest values a
    difference is taken relative to. Equal values give 0 (also both NaN); NaN against a number, inf.
    """
    out = {}
    for kind, direction, name in COMPARED:
        a, b = (m[name] if kind is None else (m[kind] if direction is None else m[kind][direction])[name]
                for m in (row, reference))
        fa, fb = (math.nan if v is None else float(v) for v in (a, b))
        key = ".".join(p for p in (kind, direction, name) if p)
        scale = max(abs(fb), floor_percent if name.endswith("_percent") else floor_nm)
        if fa == fb or (math.isnan(fa) and math.isnan(fb)):
            out[key] = 0.0
        elif scale == 0 or math.isnan(fa) or math.isnan(fb):
            out[key] = math.inf
        else:
            out[key] = abs(fa - fb) / scale
    return out


def _floors(files, overrides: dict, scan) -> tuple[float, float]:
    """(% of the x scan, nm): :data:`FLOOR_STEPS` steps of the driver's position sensor channel."""
    driver = resolve("daq_driver", AXIS_NAMESPACES["x"], files, overrides=overrides.get("daq_driver"))
    step_um = 2.0 * float(driver["ai_range_v"]) / 2 ** ADC_BITS * abs(float(driver["sensor_gain_um_per_v"]))
    return 100.0 * FLOOR_STEPS * step_um / scan.scan_size_um[0], 1e3 * FLOOR_STEPS * step_um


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


@dataclasses.dataclass(frozen=True)
class RasterJob:
    """One configuration of the command: a line rate and a method, with what is shared by all."""

    rate_hz: float
    method: str
    drive: str
    feedforward: str
    files: tuple
    overrides: dict
    lines: int | None
    out: Path
    hardware: str
    compare_sim: bool
    view: bool = False

    @property
    def label(self) -> str:
        return run_label(self.method, self.rate_hz)

    def graph(self, session, gate, cancel, hardware: str | None = None, prefix: str = ""):
        """One run of the job through the graph, booted inside ``gate``: ``(RasterRun, facts)``."""
        if cancel.is_set():
            raise GraphError(f"{self.label}: cancelled before it started")
        with gate.booting() as started:
            return run_raster_graph(session, self.drive, self.feedforward, list(self.files),
                                    _with_scan(self.overrides, self.rate_hz, self.lines),
                                    self.out / "bags" / f"{prefix}{self.label}",
                                    log_dir=self.out / "logs" / f"{prefix}{self.label}",
                                    hardware=hardware or self.hardware, after_start=started, cancelled=cancel.is_set,
                                    with_view=self.view and not prefix)


def _graph_runs(job: RasterJob, session, gate, cancel) -> tuple:
    """The job's runs through the graph (with --compare-sim, also the simulator's): ``(run, facts, sim_run)``."""
    run, facts = job.graph(session, gate, cancel)
    sim_run = job.graph(session, gate, cancel, hardware="sim", prefix="sim_")[0] if job.compare_sim else None
    return run, facts, sim_run


def _sessions(domain_id: int | None, jobs: int) -> tuple[list, list]:
    """``(sessions, leases)``: the user's domain first, then a leased free one per further job in flight."""
    user = experiment_domain_id() if domain_id is None else domain_id
    leases, skipped = [], []
    while len(leases) < jobs - 1:
        lease = lease_domain_id(1, 100)
        (skipped if lease.domain_id == user else leases).append(lease)   # never the user's own domain
    for lease in skipped:
        lease.release()
    extra = [GraphSession(lease.domain_id, node_name=f"piezo_experiment_{k + 2}") for k, lease in enumerate(leases)]
    # The user's session last: ROS_DOMAIN_ID in this process's environment is then the user's.
    return [GraphSession(user), *extra], leases


def cmd_raster(args) -> int:
    daq = args.hardware == "daq"
    if args.compare_sim and not daq:
        return _refuse("--compare-sim compares --hardware daq with the simulator: give --hardware daq")
    if args.jobs < 1:
        return _refuse(f"--jobs {args.jobs}: need at least 1")
    requested = list(QUICK_LINE_RATES_HZ) if args.quick else _line_rates(args.line_rates)
    methods = {k: paper.METHODS[k] for k in (args.methods.split(",") if args.methods else paper.METHODS)
               if k in paper.METHODS}
    unknown = sorted(set((args.methods or "").split(",")) - set(paper.METHODS) - {""})
    if unknown or not methods:
        return _refuse(f"--methods: unknown {unknown}; choose from {', '.join(paper.METHODS)}")
    user_files = params_path(args.params or "paper.yaml")
    files = raster_files(user_files, args.hardware)
    try:
        overrides = parse_overrides(args.param)
        check_overrides(overrides)
        probe = resolve("probe_sim", PROBE_NAMESPACE, files, overrides=overrides.get("probe_sim"))
        sample = sample_from_params(probe)
        rates = _valid_rates(requested, files, overrides) if daq else requested
        scans = {f: raster_scan(files, _with_scan(overrides, f, args.lines)) for f in rates}
    except ValueError as exc:
        return _refuse(str(exc))
    if not isinstance(sample, Grating):
        return _refuse(f"the metrics need a grating sample (probe_sim sample: grating), got {type(sample).__name__}")
    asked = dict(zip(rates, requested, strict=True))
    for f, want in asked.items():
        if f != want:
            print(f"--hardware daq: {want:g} Hz is {scans[f].sample_rate_hz / want:.1f} samples per line at "
                  f"{scans[f].sample_rate_hz:g} S/s: running {f:.6g} Hz ({scans[f].line_samples} samples, "
                  "the nearest whole multiple of 4)", file=sys.stderr, flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [RasterJob(f, key, drive, feedforward, tuple(files), overrides, args.lines, out, args.hardware,
                      args.compare_sim, args.view) for f in rates for key, (drive, feedforward) in methods.items()]
    # One emulator (one gRPC port) per DAQ run, one view (its ports) per --view run: those run one after another.
    in_flight = 1 if daq or args.view else min(args.jobs, len(jobs))
    t0 = time.monotonic()
    rows, images = [], {}
    sessions, leases = _sessions(args.domain_id, in_flight)
    try:
        # Closed before the sessions are: a Ctrl-C here first stops the graphs still running.
        with contextlib.closing(overlapped(jobs, sessions, _graph_runs,
                                           boot_slots=min(in_flight, MAX_BOOTS))) as results:
            for job, (run, facts, sim_run) in zip(jobs, results, strict=True):
                f, key = job.rate_hz, job.method
                images[(key, f)] = raster_images(run, sample)
                rows.append(_row(job, run, facts, sim_run, sample, images[(key, f)], scans[f], probe, asked, args))
                _report(job, rows[-1], facts, images[(key, f)], args)
    finally:
        for s in sessions:
            s.close()
        for lease in leases:
            lease.release()
    pngs = {kind: str(figure_grid(out / f"raster_{kind}.png", kind, images, {k: LABELS[k] for k in methods}, rates,
                                  sample.levels_um)) for kind in IMAGE_KINDS}
    summary = {"hardware": args.hardware, "line_rates_hz": rates, "methods": list(methods),
               "lines": next(iter(scans.values())).lines,
               "pixels_per_line": next(iter(scans.values())).pixels_per_line,
               "sample_rate_hz": next(iter(scans.values())).sample_rate_hz, "params": [str(p) for p in files],
               "figures": pngs, "graphs_in_flight": in_flight, "wall_time_s": round(time.monotonic() - t0, 2),
               "out": str(out)}
    if daq:
        summary["requested_line_rates_hz"] = requested
        summary["path_linearity_from"] = "measured_position"
    if args.compare_offline:
        summary["max_offline_difference"] = max(r["offline_difference"] for r in rows)
    if args.compare_sim:
        summary["max_sim_relative_difference"] = max(max(r["sim_relative_difference"].values()) for r in rows)
        summary["sim_tolerance"] = SIM_TOLERANCE
    json_path, csv_path = write_table(out, rows, summary)
    summary.update({"metrics_json": str(json_path), "metrics_csv": str(csv_path)})
    print()
    print(markdown_table(rows, LABELS))
    if args.compare_sim:
        print("\nthe simulator, same files, rate and seeds:\n")
        print(markdown_table([{**r, **r["sim"]} for r in rows], LABELS))
    print_json(summary)
    failed = (args.compare_offline and summary["max_offline_difference"] > 0) or \
        (args.compare_sim and summary["max_sim_relative_difference"] > SIM_TOLERANCE)
    return 1 if failed else 0


def _row(job: RasterJob, run, facts: dict, sim_run, sample, images: dict, scan, probe: dict, asked: dict,
         args) -> dict:
    """The metrics row of one job (with the offline chain's and the simulator's differences, if asked)."""
    f = job.rate_hz
    row = {"method": job.method, "scan": f"{f:g}Hz", "line_rate_hz": f, "drive": job.drive,
           "feedforward": job.feedforward, **run_metrics(run, sample, images), "graph": facts}
    if job.hardware == "daq":
        row = {**row, "hardware": "daq", "requested_line_rate_hz": asked[f]}
    if args.compare_offline:
        offline = run_metrics(run_raster(scan, sample, job.drive, job.feedforward, list(job.files[1:]),
                                         _chain(job.overrides, f, job.lines), **_coupling(probe)), sample)
        row["offline_difference"] = metric_difference({k: row[k] for k in offline}, offline)
    if sim_run is not None:
        # The simulator's path linearity from its measured path too: the same quantity as the DAQ's.
        sim_run = dataclasses.replace(sim_run, true_um=sim_run.measured_um, path_from="measured_position")
        row["sim"] = run_metrics(sim_run, sample)
        row["sim_relative_difference"] = relative_differences(row, row["sim"],
                                                              *_floors(list(job.files), job.overrides, scan))
    return row


def _report(job: RasterJob, row: dict, facts: dict, images: dict, args) -> None:
    """Write the job's .gwy files and print its line."""
    paths = write_run_images(job.out / "gwy", job.method, job.rate_hz, images,
                             {"drive": job.drive, "feedforward": job.feedforward})
    t, m = row["open_loop"]["trace"], row["measured"]["trace"]
    print(f"  {job.rate_hz:6g} Hz  {paper.METHOD_LABELS[job.method]:<28} open-loop linearity x "
          f"{t['linearity_x_percent']:6.2f} %, reconstructed {m['linearity_x_percent']:6.3f} %"
          f"  (graph {facts['wall_time_s']:.1f} s, {len(paths)} .gwy"
          + (f", offline difference {row['offline_difference']:.3g}" if args.compare_offline else "")
          + (f", largest relative difference to sim {max(row['sim_relative_difference'].values()):.2%}"
             if args.compare_sim else "") + ")", flush=True)


def _valid_rates(requested: list[float], files, overrides: dict) -> list[float]:
    """Each requested line rate as the nearest one the generators' rate makes (a whole multiple of 4 samples)."""
    fs = float(resolve("trajectory_generator", AXIS_NAMESPACES["x"], files,
                       overrides=overrides.get("trajectory_generator"))["sample_rate_hz"])
    rates = [nearest_line_rate_hz(f, fs) for f in requested]
    if len(set(rates)) != len(rates):
        raise ValueError(f"--line-rates {requested} fall on the same rates at {fs:g} S/s: {rates}")
    return rates


def _with_scan(overrides: dict, line_rate_hz: float, lines: int | None) -> dict:
    """The run's overrides: the user's, and the raster's line rate (and lines) on both generators."""
    scan = scan_overrides(line_rate_hz, lines)["trajectory_generator"]
    return {**overrides, "trajectory_generator": {**overrides.get("trajectory_generator", {}), **scan}}


def _chain(overrides: dict, line_rate_hz: float, lines: int | None) -> dict:
    """The overrides the offline chain takes (its trajectory is the scan itself; probe_sim is no chain node)."""
    return {k: v for k, v in _with_scan(overrides, line_rate_hz, lines).items() if k != "probe_sim"}


def _coupling(probe: dict) -> dict:
    """probe_sim's cross-coupling, for the offline chain's probe (its z noise and loop are not compared)."""
    return {k: probe[k] for k in ("coupling_x_to_y", "coupling_y_to_x")}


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
    p.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID for the runs' graphs (the first "
                   "of those in flight; the others on free leased ids)")
    p.add_argument("--jobs", type=int, default=2,
                   help="graphs in flight: while one streams, stops and is imaged, the next boots (default 2; "
                        "1 = one after another, all in --domain-id; --hardware daq: always 1)")
    p.add_argument("--hardware", choices=("sim", "daq"), default="sim",
                   help="sim: amplifier and tube_sim per axis, probe_sim; daq: daq_driver (two axes, the height on "
                        "ai2) against daq_emulator, at 62.5 kS/s, line rates moved to whole multiples of 4 samples")
    p.add_argument("--compare-sim", action="store_true",
                   help="with --hardware daq: also run the simulator with the same files, rate and seeds; exit 1 if "
                        "a metric differs by more than 5 %%")
    p.add_argument("--view", action="store_true",
                   help="watch each run live: the x axis, and the image as it builds, on http://127.0.0.1:8080 (or "
                        "ws://127.0.0.1:8765 in Foxglove); the runs then go one after another")
    p.add_argument("--compare-offline", action="store_true",
                   help="also run each configuration offline and report the largest metric difference")
    p.set_defaults(func=cmd_raster)
