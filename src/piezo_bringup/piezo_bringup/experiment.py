"""``piezo-experiment``: the paper's experiments through the node graph.

Every subcommand starts the real nodes as separate processes, records the run as a
rosbag2 bag and computes its numbers from the bag. The last line printed is one JSON
object. Subcommands:

- ``run``: one method at one frequency (tracking error, hysteresis width, peak input).
- ``demo``: the headline comparison at 75 Hz, all four methods, next to the paper.
- ``frf``: frequency response through the topics, against Table 1 / Table 2.
- ``hysteresis``: the 10 Hz DC-gain loop of Fig. 4.
- ``table3``: the paper's Table 3, 4 methods x 11 frequencies.
- ``report``: report.md with Figs. 2-5, error versus frequency and Table 3.

``--drive charge`` means the DC-accurate grounded-load charge amplifier (Fig. 1(b)), as in
the paper's experiments; ``--drive charge_classic`` selects the Fig. 1(a) amplifier.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from piezo_bringup import paper

__all__ = ["main"]

SUBCOMMAND_MODULES = ("piezo_bringup.exp_characterise", "piezo_bringup.exp_table3", "piezo_bringup.exp_learning")


def params_path(name: str | None) -> list[Path]:
    if not name:
        return []
    path = Path(name)
    if not path.exists():
        from piezo_bringup.graph import default_params_file

        shipped = default_params_file().parent / name
        if shipped.exists():
            return [shipped]
        raise SystemExit(f"params file {name!r} not found (nor in {shipped.parent})")
    return [path]


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--params", help="ROS 2 parameters YAML applied to the nodes (e.g. config/paper.yaml)")
    p.add_argument("--out", default="out", help="output directory")
    p.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID for the run's graph")


def print_json(obj: dict) -> None:
    print(json.dumps(obj, sort_keys=False), flush=True)


def cmd_run(args) -> int:
    from piezo_bringup.runner import GraphSession, RunConfig, run_experiment

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = RunConfig(drive=args.drive, feedforward=args.feedforward, frequency_hz=args.freq, periods=args.periods,
                    params_files=params_path(args.params),
                    bag_dir=Path(args.bag) if args.bag
                    else out / f"bag_{args.drive}_{args.feedforward}_{args.freq:g}Hz")
    session = GraphSession(args.domain_id)
    try:
        result = run_experiment(cfg, session, log_dir=out / "logs")
    finally:
        session.close()
    b = result["blocks"]
    print(f"{args.drive} drive, {args.feedforward} feedforward, {args.freq:g} Hz: rms error "
          f"{result['rms_error_percent']:.3f} %, max {result['max_error_percent']:.3f} %, hysteresis "
          f"{result['hysteresis_width_percent']:.2f} % of the 4 um range, peak input {result['peak_input_v']:.3f} V")
    print(f"blocks: desired_position {b['desired_position']} sent, amplifier_input {b['amplifier_input']}, drive "
          f"{b['drive']}, measured_position {b['measured_position']} received "
          f"(the feedforward's preview keeps the last {b['desired_position'] - b['amplifier_input']} in flight)")
    (out / "run.json").write_text(json.dumps(result, indent=2))
    print_json(result)
    return 0


def cmd_demo(args) -> int:
    from piezo_bringup.runner import GraphSession, RunConfig, run_experiment

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    params = params_path(args.params or "paper.yaml")
    session = GraphSession(args.domain_id)
    results = {}
    try:
        for key, (drive, ff) in paper.METHODS.items():
            cfg = RunConfig(drive=drive, feedforward=ff, frequency_hz=args.freq, periods=args.periods,
                            params_files=params, bag_dir=out / "bags" / f"{key}_{args.freq:g}Hz")
            r = run_experiment(cfg, session, log_dir=out / "logs" / key)
            results[key] = r
            b = r["blocks"]
            print(f"  {paper.METHOD_LABELS[key]:<28} rms {r['rms_error_percent']:7.3f} %   (blocks: "
                  f"{b['amplifier_input']} sent to the amplifier, {b['measured_position']} measured)", flush=True)
    finally:
        session.close()
    rows = paper.comparison_rows(args.freq, {k: r["rms_error_percent"] for k, r in results.items()})
    print()
    print(paper.format_comparison(args.freq, rows))
    summary = {"frequency_hz": args.freq, "rms_error_percent": {k: r["rms_error_percent"] for k, r in results.items()},
               "paper_rms_error_percent": paper.table3_row(args.freq),
               "reductions_percent": paper.reductions(results, args.freq),
               "blocks": {k: r["blocks"] for k, r in results.items()}, "out": str(out)}
    try:
        from piezo_bringup import figures

        summary["figures"] = figures.demo_figures(results, out)
    except ImportError:
        pass
    (out / "demo.json").write_text(json.dumps({"summary": summary, "runs": results}, indent=2))
    print_json(summary)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="piezo-experiment", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("run", help="one method at one frequency")
    p.add_argument("--drive", choices=["voltage", "charge", "charge_classic"], default="voltage")
    p.add_argument("--feedforward", choices=["dc", "exact", "optimal"], default="dc")
    p.add_argument("--freq", type=float, default=10.0, help="triangle frequency [Hz]")
    p.add_argument("--periods", type=int, default=None,
                   help="steady-state periods measured (default: the whole periods in 1 s, at least 3)")
    p.add_argument("--bag", help="bag directory (default OUT/bag_...)")
    _common(p)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("demo", help="headline comparison at 75 Hz, four methods")
    p.add_argument("--freq", type=float, default=75.0)
    p.add_argument("--periods", type=int, default=None)
    _common(p)
    p.set_defaults(func=cmd_demo)

    # Further subcommands live in their own modules, each with register(subparsers, common).
    import importlib

    for name in SUBCOMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
            continue
        module.register(sub, _common)
    return parser


def _terminate(*_):
    # SIGTERM (a job killed by a scheduler or CI) ends the run like Ctrl-C: the graph is
    # stopped and no node process is left behind.
    raise KeyboardInterrupt


def main(argv=None) -> int:
    import signal

    args = build_parser().parse_args(argv)
    signal.signal(signal.SIGTERM, _terminate)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print("interrupted; finished runs are kept in the output directory", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
