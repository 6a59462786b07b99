"""Print (or check) the README's node/parameter reference, generated from the nodes' declarations.

./env.sh python tools/param_reference.py           # print the Markdown
./env.sh python tools/param_reference.py --check   # exit 1 if README.md is out of date
"""

import argparse
import sys
from pathlib import Path

import piezo_daq.parameters  # noqa: F401 - registers the daq_driver table (it lives with the driver)
from piezo_model.parameters import NODE_PARAMETERS

# (package, executable, node name): the node's table lives in piezo_model.parameters.
NODES = [
    ("piezo_feedforward", "trajectory_generator", "trajectory_generator"),
    ("piezo_feedforward", "feedforward", "feedforward"),
    ("piezo_charge_amp", "amplifier", "amplifier"),
    ("piezo_plant_sim", "tube_sim", "tube_sim"),
    ("piezo_bringup", "tracking_monitor", "tracking_monitor"),
    ("piezo_bringup", "recorder", "recorder"),
    ("piezo_bringup", "relay", "relay"),
    ("piezo_daq", "daq_driver", "daq_driver"),
]
BEGIN, END = "<!-- BEGIN PARAMETER REFERENCE -->", "<!-- END PARAMETER REFERENCE -->"


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, list):
        return "[" + ", ".join(map(str, value)) + "]"
    return repr(value) if isinstance(value, str) else str(value)


def _allowed(spec) -> str:
    if spec.range is not None:
        return f"{_fmt(spec.range[0])} .. {_fmt(spec.range[1])}"
    if spec.choices:
        return ", ".join(f"`{c}`" for c in spec.choices)
    return ""


def reference() -> str:
    out = []
    for package, executable, node in NODES:
        out.append(f"#### `{executable}` ({package})\n")
        out.append("| parameter | type | default | allowed | at run time | description |")
        out.append("|---|---|---|---|---|---|")
        for spec in NODE_PARAMETERS[node]:
            out.append(f"| `{spec.name}` | {spec.type_name} | `{_fmt(spec.default)}` | {_allowed(spec)} | "
                       f"{'yes' if spec.dynamic else 'no'} | {spec.description} |")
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
