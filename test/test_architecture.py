"""The house as drawn in docs/architecture.md is the house in the code.

- The dependency list of docs/architecture.md (between the DEPENDENCIES markers) equals the packages'
  ``package.xml`` dependencies, and every import between packages is declared there.
- The simulated hardware needs no controller: colcon builds ``piezo_charge_amp`` and
  ``piezo_plant_sim`` without ``piezo_feedforward``, and they import with it hidden.
- ``lint-imports`` (the contracts in ``.importlinter``) passes, and fails on a forbidden import.
"""

from __future__ import annotations

import importlib.util
import os
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import grimp
import pytest

ROOT = Path(__file__).resolve().parent.parent
BEGIN, END = "<!-- BEGIN DEPENDENCIES -->", "<!-- END DEPENDENCIES -->"
#: Python top-level packages -> the ROS package that installs them.
PYTHON_TO_ROS = {"piezo_waveform": "piezo_msgs"}


def ros_packages() -> list[str]:
    return sorted(p.parent.name for p in (ROOT / "src").glob("*/package.xml"))


def declared(package: str) -> set[str]:
    tree = ET.parse(ROOT / "src" / package / "package.xml")
    tags = ("depend", "exec_depend", "build_depend")
    return {e.text.strip() for t in tags for e in tree.getroot().iter(t) if e.text.strip().startswith("piezo_")}


def readme_dependencies() -> dict[str, set[str]]:
    text = (ROOT / "docs" / "architecture.md").read_text()
    block = text.split(BEGIN, 1)[1].split(END, 1)[0]
    out = {}
    for line in block.splitlines():
        m = re.match(r"^\s*(piezo_\w+)\s+->\s*(.*)$", line)
        if m:
            deps = {d.strip() for d in m.group(2).split(",") if d.strip() and d.strip() != "(nothing)"}
            out[m.group(1)] = deps
    return out


PYTHON_PACKAGES = ("piezo_msgs", "piezo_waveform", "piezo_model", "piezo_feedforward", "piezo_charge_amp",
                   "piezo_plant_sim", "piezo_bringup", "piezo_experiments", "piezo_daq")


def imported() -> dict[str, set[str]]:
    """ROS package -> the ROS packages its Python imports (grimp, direct imports only).

    Needs the built overlay (``make build``; ``make test`` builds first): without ``install/`` the
    test is skipped with that reason, and with it every package must import, so that no check
    below can pass on an empty graph.
    """
    if not (ROOT / "install").is_dir():
        pytest.skip("not built: no install/ (run `make build`; `make test` builds first)")
    missing = [p for p in PYTHON_PACKAGES if not _importable(p)]
    assert not missing, f"install/ exists but {missing} do not import (source env.sh / rebuild)"
    python = list(PYTHON_PACKAGES)
    graph = grimp.build_graph(*python)
    out: dict[str, set[str]] = {}
    for a in python:
        ra = PYTHON_TO_ROS.get(a, a)
        for b in python:
            rb = PYTHON_TO_ROS.get(b, b)
            if ra != rb and graph.direct_import_exists(importer=a, imported=b, as_packages=True):
                out.setdefault(ra, set()).add(rb)
    # Every package but the messages imports another one (piezo_waveform -> piezo_msgs at least).
    assert sorted(out) == sorted(set(ros_packages()) - {"piezo_msgs"}), sorted(out)
    return out


def _importable(name: str) -> bool:

    return importlib.util.find_spec(name) is not None


def test_readme_dependency_list_is_the_package_xml_dependencies():
    drawn = readme_dependencies()
    assert sorted(drawn) == ros_packages()
    for package in ros_packages():
        assert drawn[package] == declared(package), package


def test_every_import_between_packages_is_declared():
    for package, deps in imported().items():
        undeclared = deps - declared(package)
        assert not undeclared, f"{package} imports {sorted(undeclared)} without declaring it in package.xml"


def test_declared_dependencies_are_used():
    # A package.xml dependency no import needs is a wrong arrow in the drawing (messages and
    # executables count as use: piezo_msgs by msg imports, the node packages by the launcher).
    uses = imported()
    for package in ros_packages():
        unused = declared(package) - uses.get(package, set())
        assert not unused, f"{package} declares {sorted(unused)} but imports none of it"


@pytest.mark.parametrize("package", ["piezo_charge_amp", "piezo_plant_sim"])
def test_simulated_hardware_builds_without_the_controller(package):
    res = subprocess.run([str(ROOT / "env.sh"), "colcon", "list", "--names-only", "--packages-up-to", package],
                         cwd=ROOT, capture_output=True, text=True, timeout=120, env=dict(os.environ))
    assert res.returncode == 0, res.stderr
    assert set(res.stdout.split()) == {"piezo_msgs", "piezo_model", package}


@pytest.mark.parametrize("module", ["piezo_charge_amp.amplifier_node", "piezo_plant_sim.tube_sim_node"])
def test_simulated_hardware_imports_with_the_controller_hidden(module):
    code = ("import sys, importlib.abc\n"
            "class Hide(importlib.abc.MetaPathFinder):\n"
            "    def find_spec(self, name, path=None, target=None):\n"
            "        if name.split('.')[0] in ('piezo_feedforward', 'piezo_bringup', 'piezo_experiments'):\n"
            "            raise ImportError('hidden: ' + name)\n"
            "sys.meta_path.insert(0, Hide())\n"
            f"import {module}\n"
            "print('ok', sorted(m for m in sys.modules if m.startswith('piezo_')))\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("ok") and "piezo_feedforward" not in res.stdout


def test_import_contracts_hold_and_catch_a_forbidden_import(tmp_path):
    lint = shutil.which("lint-imports")
    assert lint, "lint-imports (import-linter) is not installed"
    ok = subprocess.run([lint, "--config", str(ROOT / ".importlinter")], cwd=ROOT, capture_output=True, text=True,
                        timeout=300)
    assert ok.returncode == 0, ok.stdout + ok.stderr
    # The same contracts on a copy of the plant package that imports the controller: broken.
    src = tmp_path / "src"
    shutil.copytree(ROOT / "src" / "piezo_plant_sim" / "piezo_plant_sim", src / "piezo_plant_sim")
    (src / "piezo_plant_sim" / "core.py").write_text(
        (src / "piezo_plant_sim" / "core.py").read_text() + "\nfrom piezo_feedforward import trajectories  # noqa\n")
    env = dict(os.environ, PYTHONPATH=f"{src}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    bad = subprocess.run([lint, "--config", str(ROOT / ".importlinter"), "--no-cache"], cwd=ROOT,
                         capture_output=True, text=True, timeout=300, env=env)
    assert bad.returncode != 0, bad.stdout
    assert "piezo_plant_sim.core -> piezo_feedforward" in bad.stdout, bad.stdout
