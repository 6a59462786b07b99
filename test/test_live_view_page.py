"""The live view's own page, in a real browser: headless Chromium (Debian's, driven by Selenium).

The graph runs with ``live_view`` on free ports (its Foxglove WebSocket server and the page's HTTP
server). The browser opens ``http://127.0.0.1:<view_http_port>/``; the page learns the WebSocket
port from ``config.json``, subscribes to every view channel and plots them. The page keeps what it
decoded in ``window.piezoView``: the test reads it with ``execute_script`` and compares the
measured series with what the core's decimator makes of the measured_position blocks a probe of
ours received. The HTTP server serves the bundle and nothing else (a ``../`` request is a 404).
A screenshot of the page goes to the test's tmp_path (and to ``$PIEZO_VIEW_SCREENSHOT`` when set:
``docs/figures/live_view.png`` was taken so).

The browser test is skipped only where chromium or chromedriver is absent (``make browser`` installs
them on Debian); the HTTP server's own test (the node alone, no graph, no browser) always runs.
"""

from __future__ import annotations

import http.client
import json
import os
import shutil
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from graph_helpers import start_executable, stop_process
from piezo_bringup.live_view import MinMaxDecimator
from test_live_view import CHANNELS, _view_serving, free_port, view_graph

from piezo_msgs.msg import Waveform

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")
BLOCK = 1024
needs_browser = pytest.mark.skipif(
    CHROMIUM is None or CHROMEDRIVER is None,
    reason="the page test needs chromium and chromedriver (Debian: apt-get install chromium chromium-driver, "
           "or `make browser` as root); not found on PATH")

#: What the test reads of the page's state (window.piezoView), in one round trip.
READ_STATE = """
const v = window.piezoView;
if (!v) return null;
const m = v.series.measured;
return {connected: v.connected, subprotocol: v.subprotocol, channels: Object.keys(v.channels),
        received: v.received, decodeErrors: v.decodeErrors, error: v.error, drawn: v.drawn, redraws: v.redraws,
        tracking: v.tracking, diagnostics: v.diagnostics, driveLimits: v.driveLimits,
        measured: {sample_rate_hz: m.sample_rate_hz, bin_samples: m.bin_samples, sample_index: m.sample_index,
                   value: m.value, messages: m.messages}};
"""


@pytest.fixture(autouse=True)
def _no_proxy(monkeypatch):
    # Selenium's connection to chromedriver and the browser's to the page are on loopback.
    for key in ("http_proxy", "https_proxy", "HTTP_PROXY", "HTTPS_PROXY", "all_proxy", "ALL_PROXY"):
        monkeypatch.delenv(key, raising=False)
    monkeypatch.setenv("NO_PROXY", "127.0.0.1,localhost")


@pytest.fixture
def browser():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                "--window-size=1400,1500", "--no-proxy-server", "--disable-extensions"):
        options.add_argument(arg)
    # Both paths given: Selenium looks nothing up and downloads nothing.
    driver = webdriver.Chrome(options=options, service=Service(executable_path=CHROMEDRIVER))
    try:
        yield driver
    finally:
        driver.quit()


def _get(port: int, path: str) -> tuple[int, str, bytes]:
    """One GET with the path sent as it is (http.client does not normalise ``../``)."""
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    try:
        conn.request("GET", path)
        response = conn.getresponse()
        return response.status, response.getheader("Content-Type", ""), response.read()
    finally:
        conn.close()


def summary(state: dict | None) -> dict | None:
    """The page's state without its arrays (for a failure's message)."""
    if state is None:
        return None
    out = {k: v for k, v in state.items() if k not in ("measured", "diagnostics")}
    out["measured_points"] = len(state["measured"]["sample_index"])
    out["measured_messages"] = len(state["measured"]["messages"])
    return out


class Page:
    """The page's state, read at most every 0.25 s (the test node keeps taking its messages meanwhile)."""

    def __init__(self, driver):
        self.driver = driver
        self.state = None
        self._read_at = 0.0

    def read(self) -> dict | None:
        if time.monotonic() - self._read_at >= 0.25:
            self.state = self.driver.execute_script(READ_STATE)
            self._read_at = time.monotonic()
        return self.state

    def has(self, predicate) -> bool:
        state = self.read()
        return state is not None and predicate(state)


@needs_browser
def test_the_page_shows_the_measured_trace_within_10_s_and_its_values_are_the_topics_decimated(
        test_node, browser, tmp_path):
    ws_port, http_port = free_port(), free_port()
    while http_port == ws_port:
        http_port = free_port()
    measured = test_node.collect(Waveform, "measured_position")
    diags = test_node.collect(DiagnosticArray, "/diagnostics", 1000)
    # Real time, as a person watches it and as the view is made for (2,000 points per second of signal):
    # a batch graph runs several times faster than the view's sender, which then drops blocks between any
    # two it sends (counted), so no two of its messages would be contiguous to compare.
    # PIEZO_VIEW_PAGE_REALTIME=0 runs it in batch.
    realtime = os.environ.get("PIEZO_VIEW_PAGE_REALTIME", "1") == "1"
    # 16 s of desired and drive kept in the view: in batch they run up to 8 s ahead of measured, and the
    # error and the loop are made where measured meets them.
    view = {"view_http_port": http_port, "history_samples": 1 << 20}
    with view_graph(test_node, ws_port, view, log_dir=tmp_path, realtime=realtime) as procs:
        assert test_node.spin_until(lambda: _view_serving(diags, ws_port), 60, procs), "live_view never said it serves"
        # The HTTP server: the bundle, config.json with the WebSocket port, and nothing else.
        status, kind, body = _get(http_port, "/")
        assert (status, kind) == (200, "text/html; charset=utf-8") and b'src="bundle.js"' in body
        status, kind, body = _get(http_port, "/config.json")
        assert (status, kind, json.loads(body)) == (200, "application/json",
                                                    {"view_port": ws_port, "namespace": "/piezo"})
        assert _get(http_port, "/bundle.js")[:2] == (200, "text/javascript; charset=utf-8")
        for outside in ("/../setup.py", "/..%2fsetup.py", "/%2e%2e/package.xml", "/web/", "/.built", "/dist/"):
            assert _get(http_port, outside)[0] == 404, outside

        # The graph streams before the page loads: the 10 s are the page's, not the graph's start-up.
        assert test_node.spin_until(lambda: len(measured) >= 1, 60, procs), "no measured_position block"
        page = Page(browser)
        browser.get(f"http://127.0.0.1:{http_port}/")
        loaded = time.monotonic()
        # Within 10 s of loading: connected, subscribed, measured points decoded and drawn.
        assert test_node.spin_until(lambda: page.has(lambda s: s["drawn"].get("measured", 0) > 0), 10, procs), \
            f"{len(measured)} measured_position blocks on the topic; the page: {json.dumps(summary(page.state))}"
        shown_after_s = time.monotonic() - loaded
        # Then enough to compare, and a tracking report and a diagnostics summary on the page.
        assert test_node.spin_until(lambda: page.has(
            lambda s: len(s["measured"]["messages"]) >= 60 and s["received"].get("tracking", 0) >= 1
            and s["received"].get("diagnostics", 0) >= 1 and s["received"].get("drive_limits", 0) >= 1
            and all(s["drawn"].get(c, 0) > 0 for c in ("desired", "error", "drive", "current", "hysteresis"))),
            90, procs), json.dumps(summary(page.state))
        page._read_at = 0.0
        state = page.read()
        shot = tmp_path / "live_view.png"
        assert browser.save_screenshot(str(shot))
        if os.environ.get("PIEZO_VIEW_SCREENSHOT"):
            shutil.copyfile(shot, os.environ["PIEZO_VIEW_SCREENSHOT"])
        footer = browser.find_element("id", "status").text
    print(f"measured trace shown {shown_after_s:.2f} s after loading; {len(state['measured']['sample_index'])} "
          f"points kept; received {state['received']}; screenshot {shot}")
    assert state["connected"] and state["subprotocol"] == "foxglove.sdk.v1"
    assert set(state["channels"]) == CHANNELS
    assert state["decodeErrors"] == 0 and state["error"] == "", state["error"]
    assert footer.startswith("connected to piezo /piezo live_view"), footer
    assert state["driveLimits"]["drive_quantity"] == "voltage" and state["driveLimits"]["load_capacitance_f"] > 0
    assert any(s["name"].endswith("tube_sim") for s in state["diagnostics"]["statuses"])
    assert set(state["tracking"]) >= {"rms_error_percent", "max_error_percent", "first_sample"}

    # The page's measured series against the probe's blocks, decimated by the core's decimator.
    blocks = {m.first_sample: np.array(m.samples) for m in measured}
    fs = measured[0].sample_rate
    page_measured = state["measured"]
    assert page_measured["sample_rate_hz"] == fs
    index = np.array(page_measured["sample_index"], dtype=np.int64)
    value = np.array([np.nan if v is None else v for v in page_measured["value"]], dtype=float)
    assert len(index) == sum(m["points"] for m in page_measured["messages"])
    compared, start = 0, 0
    for prev, msg in zip(page_measured["messages"], page_measured["messages"][1:]):
        start += prev["points"]
        idx, val = index[start:start + msg["points"]], value[start:start + msg["points"]]
        # Only where the node's stream ran on from the block before (its bins then are whole).
        if prev["first_sample"] + prev["block_samples"] != msg["first_sample"] or not len(idx):
            continue
        b = page_measured["bin_samples"]
        lo, hi = int(idx[0]) - int(idx[0]) % b, int(idx[-1]) - int(idx[-1]) % b + b
        starts = range(lo - lo % BLOCK, hi, BLOCK)
        if not all(s in blocks for s in starts):
            continue
        ei, ev = MinMaxDecimator(fs, 2000.0).add(starts[0], np.concatenate([blocks[s] for s in starts]), fs)
        sel = (ei >= lo) & (ei < hi)
        np.testing.assert_array_equal(idx, ei[sel])
        np.testing.assert_allclose(val, ev[sel], rtol=0, atol=1e-9)
        compared += len(idx)
    assert compared >= 50 * 30, compared     # points of at least 50 of the page's messages were checked


def _serving(port: int, proc, timeout_s: float = 60.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            _get(port, "/config.json")
            return True
        except OSError:
            time.sleep(0.1)
    return False


@pytest.mark.parametrize("built", [True, False])
def test_the_page_server_serves_the_bundle_and_config_only_and_says_when_the_page_was_not_built(
        built, tmp_path, monkeypatch):
    ws_port, http_port = free_port(), free_port()
    if not built:      # a build without npm: no bundle where the node looks
        monkeypatch.setenv("PIEZO_VIEW_PAGE_DIR", str(tmp_path / "empty"))
    proc = start_executable("piezo_bringup", "live_view", "-p", f"view_port:={ws_port}", "-p",
                            f"view_http_port:={http_port}", log_path=tmp_path / "live_view.log")
    try:
        assert _serving(http_port, proc), (tmp_path / "live_view.log").read_text()
        status, kind, body = _get(http_port, "/config.json")
        assert (status, kind, json.loads(body)) == (200, "application/json",
                                                    {"view_port": ws_port, "namespace": "/piezo"})
        status, kind, body = _get(http_port, "/")
        if built:
            assert (status, kind) == (200, "text/html; charset=utf-8") and b'src="bundle.js"' in body
            assert _get(http_port, "/bundle.js")[:2] == (200, "text/javascript; charset=utf-8")
            assert _get(http_port, "/bundle.css")[:2] == (200, "text/css; charset=utf-8")
        else:
            assert (status, kind) == (503, "text/plain; charset=utf-8") and b"make build" in body, body
        for outside in ("/../setup.py", "/..%2fsetup.py", "/%2e%2e/package.xml", "/web/", "/.built", "/dist/",
                        "/../../../etc/passwd", "/config"):
            assert _get(http_port, outside)[0] == 404, outside
    finally:
        stop_process(proc)
