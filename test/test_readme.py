"""The README's parameter reference is the nodes' own declarations (regenerate with tools/param_reference.py)."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_parameter_reference_is_up_to_date():
    proc = subprocess.run([sys.executable, str(ROOT / "tools" / "param_reference.py"), "--check"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
