"""The README stays true: its parameter reference is the nodes' own tables, and its commands run.

Every ```bash block of the README carries a marker in the HTML comment just before it:

- ``<!-- readme-test: run [expect "TEXT"] -->``: run here, exactly as written (one bash script, from
  the repository root); it must exit 0 (and print TEXT);
- ``<!-- readme-test: interrupt-after N [expect "TEXT"] -->``: a command that runs until Ctrl-C:
  after N seconds it gets a SIGINT, as from a terminal, and must exit 0 without a traceback;
- ``<!-- readme-test: skip REASON -->``: cannot run here (``ros2 ...``: no ros2 command line on
  these machines; ``make test``: this test itself). The list is kept short and each says why.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
MARKER = re.compile(r'<!-- readme-test: (run|interrupt-after (\d+)|skip (.+?))(?: expect "([^"]+)")? -->\s*$')


def bash_blocks() -> list[dict]:
    """Every ```bash block with its marker."""
    lines = README.splitlines()
    blocks = []
    i = 0
    while i < len(lines):
        if lines[i].strip() == "```bash":
            j = next(k for k in range(i + 1, len(lines)) if lines[k].strip() == "```")
            marker = MARKER.match(lines[i - 1].strip()) if i > 0 else None
            blocks.append({"line": i + 1, "code": "\n".join(lines[i + 1:j]), "marker": marker})
            i = j
        i += 1
    return blocks


BLOCKS = bash_blocks()


def test_parameter_reference_is_up_to_date():
    proc = subprocess.run([sys.executable, str(ROOT / "tools" / "param_reference.py"), "--check"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_every_command_block_is_marked_and_the_skip_list_is_short():
    unmarked = [b["line"] for b in BLOCKS if b["marker"] is None]
    assert not unmarked, f"README.md lines {unmarked}: a ```bash block without a readme-test marker"
    skipped = [b for b in BLOCKS if b["marker"].group(3)]
    assert len(skipped) <= 7, [(b["line"], b["marker"].group(3)) for b in skipped]
    assert all(len(b["marker"].group(3)) > 10 for b in skipped)   # each says why
    assert len([b for b in BLOCKS if not b["marker"].group(3)]) >= 3


def _id(block) -> str:
    return f"line{block['line']}"


RUNNABLE = [b for b in BLOCKS if b["marker"] is not None and not b["marker"].group(3)]


@pytest.mark.parametrize("block", RUNNABLE, ids=[_id(b) for b in RUNNABLE])
def test_readme_command_block_runs(block):
    m = block["marker"]
    script = "set -euo pipefail\n" + block["code"] + "\n"
    env = dict(os.environ)
    if m.group(1) == "run":
        proc = subprocess.run(["bash", "-c", script], cwd=ROOT, env=env, capture_output=True, text=True,
                              timeout=900)
        out = proc.stdout + proc.stderr
        assert proc.returncode == 0, f"README line {block['line']}:\n{block['code']}\n---\n{out[-4000:]}"
    else:
        after_s = int(m.group(2))
        proc = subprocess.Popen(["bash", "-c", script], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True, start_new_session=True)
        try:
            try:
                proc.wait(timeout=after_s)
            except subprocess.TimeoutExpired:
                pass
            assert proc.poll() is None, f"README line {block['line']} exited early:\n{proc.stdout.read()[-4000:]}"
            os.killpg(proc.pid, signal.SIGINT)   # Ctrl-C in a terminal: the whole foreground group
            out, _ = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        assert proc.returncode == 0, f"README line {block['line']}: exit {proc.returncode}\n{out[-4000:]}"
    assert "Traceback" not in out, out[-4000:]
    if m.group(4):
        assert m.group(4) in out, f"README line {block['line']}: no {m.group(4)!r} in\n{out[-3000:]}"
    time.sleep(0.5)
