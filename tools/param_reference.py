"""Print (or check) the README's node/parameter reference, generated from the nodes' declarations.

    ./env.sh python tools/param_reference.py           # print the Markdown
    ./env.sh python tools/param_reference.py --check   # exit 1 if README.md is out of date
"""

import argparse
import importlib
import sys
from pathlib import Path

NODES = [
    ("piezo_feedforward", "trajectory_generator", "piezo_feedforward.trajectory_node"),
    ("piezo_feedforward", "feedforward", "piezo_feedforward.feedforward_node"),
    ("piezo_charge_amp", "amplifier", "piezo_charge_amp.amplifier_node"),
    ("piezo_plant_sim", "tube_sim", "piezo_plant_sim.tube_sim_node"),
    ("piezo_bringup", "tracking_monitor", "piezo_bringup.monitor_node"),
    ("piezo_bringup", "recorder", "piezo_bringup.recorder_node"),
]
BEGIN, END = "<!-- BEGIN PARAMETER REFERENCE -->", "<!-- END PARAMETER REFERENCE -->"


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, list):
        return "[" + ", ".join(map(str, value)) + "]"
    return repr(value) if isinstance(value, str) else str(value)


def reference() -> str:
    out = []
    for package, executable, module in NODES:
        params = importlib.import_module(module).PARAMETERS
        out.append(f"#### `{executable}` ({package})\n")
        out.append("| parameter | default | range | description |")
        out.append("|---|---|---|---|")
        for name, spec in params.items():
            rng = f"{_fmt(spec[2][0])} .. {_fmt(spec[2][1])}" if len(spec) > 2 else ""
            out.append(f"| `{name}` | `{_fmt(spec[0])}` | {rng} | {spec[1]} |")
        out.append("")
    return "\n".join(out).rstrip() + "\n"


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--check", action="store_true")
    ap.add_argument("--write", action="store_true", help="replace the section in README.md")
    args = ap.parse_args()
    text = reference()
    readme = Path(__file__).resolve().parents[1] / "README.md"
    if args.check or args.write:
        doc = readme.read_text()
        head, _, rest = doc.partition(BEGIN)
        _, _, tail = rest.partition(END)
        new = f"{head}{BEGIN}\n{text}{END}{tail}"
        if args.write:
            readme.write_text(new)
            return 0
        if new != doc:
            print("README.md parameter reference is out of date: run ./env.sh python tools/param_reference.py --write")
            return 1
        return 0
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
