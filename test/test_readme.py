"""The README's parameter reference is the nodes' own declarations (regenerate with tools/param_reference.py)."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_parameter_reference_is_up_to_date():
    proc = subprocess.run([sys.executable, str(ROOT / "tools" / "param_reference.py"), "--check"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_readme_names_the_two_commands_and_every_executable():
    text = (ROOT / "README.md").read_text()
    for needle in ("make demo", "make test", "trajectory_generator", "feedforward", "amplifier", "tube_sim",
                   "tracking_monitor", "recorder", "positioning.launch.py", "ros2 bag record"):
        assert needle in text, needle
