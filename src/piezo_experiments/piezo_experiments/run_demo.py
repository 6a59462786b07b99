"""``piezo-experiment run`` (one method, one frequency) and ``piezo-experiment demo`` (the 75 Hz headline)."""

from __future__ import annotations

import json
from pathlib import Path

from piezo_bringup.graph_run import GraphSession

from piezo_experiments import figures, paper
from piezo_experiments.common import DRIVE_CHOICES, add_common, finite_or_fail, print_json, run_params
from piezo_experiments.runner import RunConfig, run_experiment

__all__ = ["cmd_demo", "cmd_run", "print_run_report", "register"]


def print_run_report(label: str, result: dict, range_um: float = 4.0) -> None:
    """The two lines ``run`` prints about a run (``analyse`` prints them about any bag)."""
    b = result["blocks"]
    print(f"{label}: rms error "
          f"{result['rms_error_percent']:.3f} %, max {result['max_error_percent']:.3f} %, hysteresis "
          f"{result['hysteresis_width_percent']:.2f} % of the {range_um:g} um range, peak input "
          f"{result['peak_input_v']:.3f} V")
    print(f"blocks: desired_position {b['desired_position']} sent, amplifier_input {b['amplifier_input']}, "
          f"measured_position {b['measured_position']} received (the feedforward's preview keeps the last "
          f"{b['desired_position'] - b['amplifier_input']} in flight)")


def cmd_run(args) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = RunConfig(drive=args.drive, feedforward=args.feedforward, frequency_hz=args.freq, periods=args.periods,
                    params_files=run_params(args), hardware=args.hardware,
                    bag_dir=Path(args.bag) if args.bag
                    else out / f"bag_{args.drive}_{args.feedforward}_{args.freq:g}Hz")
    with GraphSession(args.domain_id, args.namespace) as session:
        result = run_experiment(cfg, session, namespace=args.namespace, log_dir=out / "logs")
    print_run_report(f"{args.drive} drive, {args.feedforward} feedforward, {args.freq:g} Hz", result)
    (out / "run.json").write_text(json.dumps(result, indent=2))
    print_json(result)
    return finite_or_fail(result)


def cmd_demo(args) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    params = run_params(args, "paper.yaml")
    results = {}
    with GraphSession(args.domain_id, args.namespace) as session:
        for key, (drive, ff) in paper.METHODS.items():
            cfg = RunConfig(drive=drive, feedforward=ff, frequency_hz=args.freq, periods=args.periods,
                            params_files=params, hardware=args.hardware,
                            bag_dir=out / "bags" / f"{key}_{args.freq:g}Hz")
            r = run_experiment(cfg, session, namespace=args.namespace, log_dir=out / "logs" / key)
            results[key] = r
            b = r["blocks"]
            print(f"  {paper.METHOD_LABELS[key]:<28} rms {r['rms_error_percent']:7.3f} %   (blocks: "
                  f"{b['amplifier_input']} sent to the amplifier, {b['measured_position']} measured)", flush=True)
    rows = paper.comparison_rows(args.freq, {k: r["rms_error_percent"] for k, r in results.items()})
    print()
    print(paper.format_comparison(args.freq, rows))
    summary = {"frequency_hz": args.freq, "rms_error_percent": {k: r["rms_error_percent"] for k, r in results.items()},
               "paper_rms_error_percent": paper.table3_row(args.freq),
               "reductions_percent": paper.reductions(results, args.freq),
               "blocks": {k: r["blocks"] for k, r in results.items()}, "out": str(out)}
    summary["figures"] = figures.demo_figures(results, out)
    (out / "demo.json").write_text(json.dumps({"summary": summary, "runs": results}, indent=2))
    print_json(summary)
    return max(finite_or_fail(r) for r in results.values())


def register(sub) -> None:
    p = sub.add_parser("run", help="one method at one frequency")
    p.add_argument("--drive", choices=DRIVE_CHOICES, default="voltage")
    p.add_argument("--feedforward", choices=["dc", "exact", "optimal"], default="dc")
    p.add_argument("--freq", type=float, default=10.0, help="triangle frequency [Hz]")
    p.add_argument("--periods", type=int, default=None,
                   help="steady-state periods measured (default: the whole periods in 1 s, at least 3)")
    p.add_argument("--bag", help="bag directory (default OUT/bag_...)")
    add_common(p)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("demo", help="headline comparison at 75 Hz, four methods")
    p.add_argument("--freq", type=float, default=75.0)
    p.add_argument("--periods", type=int, default=None)
    add_common(p)
    p.set_defaults(func=cmd_demo)
