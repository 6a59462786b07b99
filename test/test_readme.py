"""The README and docs/ stay true: their commands run, their links resolve, the parameter reference is current.

Every ```bash block of README.md and of every Markdown file under docs/ carries a marker in the HTML
comment just before it:

- ``<!-- readme-test: run [expect "TEXT"] -->``: run here, exactly as written (one bash script, from
  the repository root); it must exit 0 (and print TEXT);
- ``<!-- readme-test: interrupt expect "TEXT" -->``: a command that runs until Ctrl-C: once it has
  printed TEXT (it must not exit before) it gets a SIGINT, as from a terminal, and must then exit 0
  without a traceback;
- ``<!-- readme-test: skip REASON -->``: cannot run here (``ros2 ...``: no ros2 command line on
  these machines; ``make test``: this test itself). The list is kept short and each says why.

A block repeated elsewhere with the same marker (the README's tour shows commands the reference
explains) runs once. Every relative link (``[text](path#anchor)``, images too) must name a file
that exists and, for a Markdown file, a heading in it.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md"] + sorted((ROOT / "docs").rglob("*.md"))
MARKER = re.compile(r'<!-- readme-test: (run|interrupt|skip (.+?))(?: expect "([^"]+)")? -->\s*$')
MARKER_FORMS = ('<!-- readme-test: run [expect "TEXT"] -->', '<!-- readme-test: interrupt expect "TEXT" -->',
                "<!-- readme-test: skip REASON -->")
#: A command that runs until Ctrl-C must print its text within this [s]; a loaded machine is slow,
#: so this is a deadline for a hang, not a duration the command is expected to take.
INTERRUPT_DEADLINE_S = 300.0
RUN_TIMEOUT_S = 900.0


def _rel(path: Path) -> str:
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def bash_blocks(path: Path) -> list[dict]:
    """Every ```bash block of one page, with the marker line before it (or None)."""
    lines = path.read_text().splitlines()
    blocks = []
    i = 0
    while i < len(lines):
        if lines[i].strip() == "```bash":
            j = next(k for k in range(i + 1, len(lines)) if lines[k].strip() == "```")
            before = lines[i - 1].strip() if i > 0 else ""
            blocks.append({"where": f"{_rel(path)}:{i + 1}", "code": "\n".join(lines[i + 1:j]),
                           "before": before, "marker": MARKER.match(before)})
            i = j
        i += 1
    return blocks


BLOCKS = [b for page in PAGES for b in bash_blocks(page)]


def _kind(block) -> str:
    m = block["marker"]
    return "skip" if m.group(2) else m.group(1)


def test_every_command_block_is_marked_and_the_skip_list_is_short():
    unmarked = [(b["where"], b["before"]) for b in BLOCKS if b["marker"] is None]
    assert not unmarked, f"```bash blocks without a readme-test marker before them (forms: {MARKER_FORMS}): {unmarked}"
    no_text = [b["where"] for b in BLOCKS if _kind(b) == "interrupt" and not b["marker"].group(3)]
    assert not no_text, f"an interrupt block needs the text to wait for (expect \"TEXT\"): {no_text}"
    skipped = [b for b in BLOCKS if _kind(b) == "skip"]
    assert len(skipped) <= 7, [(b["where"], b["marker"].group(2)) for b in skipped]
    assert all(len(b["marker"].group(2)) > 10 for b in skipped)   # each says why
    assert len([b for b in BLOCKS if _kind(b) != "skip"]) >= 3


def _runnable() -> list[dict]:
    """The blocks to execute, a repeated one (same code, same marker) once, named by every place it is."""
    unique: dict[tuple[str, str], dict] = {}
    for b in BLOCKS:
        if b["marker"] is None or _kind(b) == "skip":
            continue
        key = (b["code"].strip(), b["marker"].group(0))
        if key in unique:
            unique[key]["also"].append(b["where"])
        else:
            unique[key] = dict(b, also=[])
    return list(unique.values())


RUNNABLE = _runnable()


def _where(block) -> str:
    return " = ".join([block["where"]] + block["also"])


class _Output:
    """Collects a process's output on a thread, and says when a text has appeared in it."""

    def __init__(self, stream, text: str | None):
        self._chunks: list[str] = []
        self._text = text
        self.seen = threading.Event()
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream):
        for line in stream:
            self._chunks.append(line)
            if self._text and self._text in line:
                self.seen.set()

    def text(self, join_s: float = 0.0) -> str:
        if join_s:
            self._thread.join(join_s)
        return "".join(self._chunks)


def _interrupt_when_printed(block, script: str) -> tuple[int, str]:
    """Start the block; once it printed its text, Ctrl-C it (SIGINT to its process group)."""
    where, text = _where(block), block["marker"].group(3)
    proc = subprocess.Popen(["bash", "-c", script], cwd=ROOT, env=dict(os.environ), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    output = _Output(proc.stdout, text)
    try:
        deadline = time.monotonic() + INTERRUPT_DEADLINE_S
        while not output.seen.wait(0.2) and proc.poll() is None and time.monotonic() < deadline:
            pass
        if not output.seen.is_set():
            why = f"before it exited ({proc.returncode})" if proc.poll() is not None \
                else f"within {INTERRUPT_DEADLINE_S:.0f} s"
            pytest.fail(f"{where}: {text!r} not printed {why}\n{output.text(5)[-4000:]}")
        assert proc.poll() is None, \
            f"{where}: exited ({proc.returncode}) instead of running until Ctrl-C:\n{output.text(5)[-4000:]}"
        os.killpg(proc.pid, signal.SIGINT)   # Ctrl-C in a terminal: the whole foreground group
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            proc.wait()
    return proc.returncode, output.text(10)


def _run(block, script: str) -> tuple[int, str]:
    """Run the block to its end; a hang is stopped, with every process it started, after RUN_TIMEOUT_S."""
    proc = subprocess.Popen(["bash", "-c", script], cwd=ROOT, env=dict(os.environ), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=RUN_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
        pytest.fail(f"{_where(block)}: still running after {RUN_TIMEOUT_S:.0f} s\n{out[-4000:]}")
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode, out


# The blocks' own deadlines (above) report first, naming the block, whatever limit the suite sets.
@pytest.mark.timeout(RUN_TIMEOUT_S + 120)
@pytest.mark.parametrize("block", RUNNABLE, ids=[b["where"] for b in RUNNABLE])
def test_command_block_runs(block):
    m, where = block["marker"], _where(block)
    script = "set -euo pipefail\n" + block["code"] + "\n"
    if _kind(block) == "run":
        returncode, out = _run(block, script)
        assert returncode == 0, f"{where}:\n{block['code']}\n---\n{out[-4000:]}"
    else:
        returncode, out = _interrupt_when_printed(block, script)
        assert returncode == 0, f"{where}: exit {returncode} after Ctrl-C\n{out[-4000:]}"
    assert "Traceback" not in out, f"{where}:\n{out[-4000:]}"
    if m.group(3):
        assert m.group(3) in out, f"{where}: no {m.group(3)!r} in\n{out[-3000:]}"


def _fake_block(code: str) -> dict:
    return {"where": "fake.md:1", "also": [], "code": code,
            "marker": MARKER.match('<!-- readme-test: interrupt expect "ready" -->')}


def test_an_interrupt_block_is_stopped_once_it_printed_its_text():
    code = "trap 'echo stopped; exit 0' INT\necho ready\nwhile :; do sleep 0.1; done"
    returncode, out = _interrupt_when_printed(_fake_block(code), code)
    assert returncode == 0 and "ready" in out and "stopped" in out, (returncode, out)


def test_an_interrupt_block_that_exits_early_never_prints_or_fails_on_ctrl_c_is_caught(monkeypatch):
    with pytest.raises(pytest.fail.Exception, match="before it exited"):
        _interrupt_when_printed(_fake_block("echo other"), "echo other")
    code = "trap 'exit 3' INT\necho ready\nwhile :; do sleep 0.1; done"
    assert _interrupt_when_printed(_fake_block(code), code)[0] == 3   # test_command_block_runs asserts 0
    monkeypatch.setattr(sys.modules[__name__], "INTERRUPT_DEADLINE_S", 1.0)
    with pytest.raises(pytest.fail.Exception, match="not printed within 1 s"):
        _interrupt_when_printed(_fake_block("sleep 30"), "sleep 30")


def test_parameter_reference_is_up_to_date():
    proc = subprocess.run([sys.executable, str(ROOT / "tools" / "param_reference.py"), "--check"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr


# --- links -------------------------------------------------------------------------------------

LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")


def _prose_lines(text: str):
    """Lines outside fenced code blocks, with inline code spans blanked (a link there is not a link)."""
    fence = False
    for n, line in enumerate(text.splitlines(), 1):
        if line.strip().startswith("```"):
            fence = not fence
            continue
        if not fence:
            yield n, re.sub(r"`[^`]*`", lambda c: "x" * len(c.group(0)), line)


def _raw_headings(text: str):
    fence = False
    for line in text.splitlines():
        if line.strip().startswith("```"):
            fence = not fence
        elif not fence and (m := HEADING.match(line)):
            yield m.group(2)


def anchors(path: Path) -> set[str]:
    """The anchors GitHub gives the page's headings: lower case, punctuation dropped, spaces to hyphens,
    a repeated heading numbered -1, -2, ..."""
    seen: dict[str, int] = {}
    out = set()
    for heading in _raw_headings(path.read_text()):
        plain = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading)   # a link in a heading: its text
        slug = re.sub(r"[^\w\- ]", "", plain.lower()).replace(" ", "-")
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def relative_links(path: Path) -> list[tuple[int, str]]:
    links = []
    for n, line in _prose_lines(path.read_text()):
        for m in LINK.finditer(line):
            target = m.group(1)
            if not re.match(r"^[a-z][a-z0-9+.-]*:", target):   # http:, https:, mailto: are not checked here
                links.append((n, target))
    return links


def broken_links(pages: list[Path]) -> list[str]:
    broken = []
    for page in pages:
        for n, target in relative_links(page):
            file_part, _, anchor = target.partition("#")
            dest = (page.parent / file_part).resolve() if file_part else page
            if not dest.exists():
                broken.append(f"{_rel(page)}:{n}: {target} (no such file)")
            elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
                broken.append(f"{_rel(page)}:{n}: {target} (no heading with that anchor in {_rel(dest)})")
    return broken


def test_every_relative_link_resolves():
    broken = broken_links(PAGES)
    assert not broken, "\n".join(broken)


def test_the_link_check_can_fail(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("# A `code` title: here\n\n## Twice\n\n## Twice\n\n"
                    "[ok](#a-code-title-here) [ok](#twice-1) [bad](#nope) `[not a link](nowhere.md)`\n"
                    "```\n[not a link either](nowhere.md)\n```\n[bad file](nowhere.md) ![ok](page.md#twice)\n")
    assert anchors(page) == {"a-code-title-here", "twice", "twice-1"}
    assert broken_links([page]) == [f"{page}:7: #nope (no heading with that anchor in {page})",
                                    f"{page}:11: nowhere.md (no such file)"]
