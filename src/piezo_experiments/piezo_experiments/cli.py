"""``piezo-experiment``: the paper's experiments through the node graph.

Every subcommand starts the real nodes as separate processes, records the run as a rosbag2 bag
and computes its numbers from the bag. The last line printed is one JSON object. Subcommands:

- ``run``: one method at one frequency (tracking error, hysteresis width, peak input).
- ``analyse BAG``: the report of ``run`` for a recorded bag (ours, or one ``ros2 bag record`` wrote).
- ``demo``: the headline comparison at 75 Hz, all four methods, next to the paper.
- ``frf``: frequency response through the topics, against Table 1 / Table 2.
- ``hysteresis``: the 10 Hz DC-gain loop of Fig. 4.
- ``table3``: the paper's Table 3, 4 methods x 11 frequencies (``--ilc`` adds iterative learning).
- ``report``: report.md with Figs. 2-5, error versus frequency and Table 3.
- ``identify``: a model (eq. 9) identified through the topics; ``ilc``: iterative learning.
- ``raster``: raster images of a grating, four methods x line rates, two axes and probe_sim
  through the graph (``.gwy`` files, a figure grid, the metrics table).
- ``calibrate-hysteresis``, ``calibrate-scenario``: how the shipped hysteresis and the paper
  scenario were calibrated (offline, the same cores).

``--drive charge`` means the DC-accurate grounded-load charge amplifier (Fig. 1(b)), as in the
paper's experiments; ``--drive charge_classic`` selects the Fig. 1(a) amplifier. ``--hosts split``
runs any of them across two hosts made on this machine (:mod:`piezo_bringup.hosts`: the hardware
side on host B, the rest and the experiment itself on host A; needs root). ``-p NODE.PARAM:=VALUE``
sets a node's parameter on top of ``--params``. Exit status: 0, 1 if a run failed, lost samples or
measured nothing usable, 2 for a bad ``-p`` (an unknown node or parameter), 3 if a graph already
runs in the namespace, 130 on Ctrl-C (the runs finished so far are kept).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys

from piezo_bringup.analysis import AnalysisError, LostSamples
from piezo_bringup.bagio import BagError
from piezo_bringup.hosts import RIG_ENV, run_split
from piezo_bringup.launcher import EXIT_ALREADY_RUNNING, GraphError, GraphRunning

from piezo_experiments import analyse_cmd, calibration, characterise, identify_cmd, learning, raster_cmd, run_demo
from piezo_experiments.table3 import commands as table3_commands

__all__ = ["build_parser", "main"]

COMMAND_MODULES = (run_demo, analyse_cmd, characterise, table3_commands, identify_cmd, learning, calibration,
                   raster_cmd)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="piezo-experiment", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for module in COMMAND_MODULES:
        module.register(sub)
    return parser


def _terminate(*_):
    # SIGTERM (a job killed by a scheduler or CI) ends the run like Ctrl-C: the graph is
    # stopped (its amplifier ramped to zero) and no node process is left behind.
    raise KeyboardInterrupt


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    if getattr(args, "hosts", "one") == "split" and not os.environ.get(RIG_ENV):
        # The experiment itself runs on host A (its probe and recorder are workstation nodes).
        return run_split([sys.executable, "-m", "piezo_experiments.cli", *argv])
    signal.signal(signal.SIGTERM, _terminate)
    try:
        return args.func(args)
    except GraphRunning as exc:
        print(f"piezo-experiment: refused: {exc}", file=sys.stderr)
        return EXIT_ALREADY_RUNNING
    except GraphError as exc:
        print(f"piezo-experiment: {exc}", file=sys.stderr)
        return 1
    except LostSamples as exc:
        print(f"piezo-experiment: {exc}", file=sys.stderr)
        return 1
    except (AnalysisError, BagError) as exc:
        print(f"piezo-experiment: the run measured nothing usable: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted; finished runs are kept in the output directory", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
