"""The live view's cost in ``make bench``: the graph with and without a browser on the view, side by side.

Two real-time trials of the full graph at the same rate and block size, one right after the
other (the same background load): without ``live_view``, then with it and a headless Chromium on
its page (http, then the Foxglove WebSocket protocol, every channel decoded and plotted). Each
gives the graph's underruns, late drops (blocks tube_sim got after their due time), lost blocks
and p99 latency, and the second the view node's CPU share (% of one core; target 10 %). Where
Chromium or its driver is absent, a WebSocket client of our own takes every channel instead (said
in the table). :class:`ViewWatcher` is that browser (or client), in a thread of its own.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import socket
import threading
import time

__all__ = ["VIEW_CPU_TARGET_PERCENT", "ViewWatcher", "free_ports", "view_trials"]

#: The issue's budget for the view node at 63 kS/s with one client [% of one core].
VIEW_CPU_TARGET_PERCENT = 10.0
_SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
_READ_STATE = ("const s = window.piezoView; return s ? {connected: s.connected, received: s.received, "
               "decodeErrors: s.decodeErrors, redraws: s.redraws} : null;")


def free_ports(n: int) -> list[int]:
    """``n`` distinct TCP ports free on loopback now."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket()
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


class ViewWatcher:
    """A headless Chromium on the view's page (or, without one, a protocol client), counting what it gets.

    Parameters
    ----------
    ws_port, http_port : int
        The view's WebSocket and HTTP ports.
    prefer : {'browser', 'client'}
        The browser if Chromium and chromedriver are on PATH, else (or with 'client') our client.

    """

    def __init__(self, ws_port: int, http_port: int, prefer: str = "browser"):
        self.ws_port, self.http_port = ws_port, http_port
        chromium = shutil.which("chromium") or shutil.which("chromium-browser")
        driver = shutil.which("chromedriver")
        self.mode = "browser" if prefer == "browser" and chromium and driver else "client"
        self._paths = (chromium, driver)
        self.summary = {"mode": self.mode, "connected": False, "messages": 0, "error": ""}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bench_view_watcher", daemon=True)

    def start(self) -> ViewWatcher:
        self._thread.start()
        return self

    def stop(self) -> dict:
        """Stop watching; ``{'mode', 'connected', 'messages', 'error', ...}``."""
        self._stop.set()
        self._thread.join(30)
        return dict(self.summary)

    def _run(self) -> None:
        try:
            (self._browse if self.mode == "browser" else self._listen)()
        except Exception as exc:  # noqa: BLE001 - a watcher's failure is the trial's fact, never the bench's end
            self.summary["error"] = f"{type(exc).__name__}: {exc}"

    def _browse(self) -> None:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service

        options = webdriver.ChromeOptions()
        options.binary_location = self._paths[0]
        for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                    "--window-size=1400,1500", "--no-proxy-server", "--disable-extensions"):
            options.add_argument(arg)
        browser = webdriver.Chrome(options=options, service=Service(executable_path=self._paths[1]))
        try:
            while not self._stop.is_set():
                state = browser.execute_script(_READ_STATE)
                if state is None:          # not loaded yet (the view may still be starting): load it
                    try:
                        browser.get(f"http://127.0.0.1:{self.http_port}/")
                    except Exception:  # noqa: BLE001 - refused while the view starts
                        self._stop.wait(0.5)
                    continue
                self.summary.update(connected=bool(state["connected"]), messages=sum(state["received"].values()),
                                    decode_errors=state["decodeErrors"], redraws=state["redraws"])
                self._stop.wait(1.0)
        finally:
            browser.quit()

    def _listen(self) -> None:
        from websockets.sync.client import connect

        deadline = time.monotonic() + 60
        while not self._stop.is_set():
            try:
                ws = connect(f"ws://127.0.0.1:{self.ws_port}", subprotocols=_SUBPROTOCOLS, max_size=None,
                             proxy=None)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                self._stop.wait(0.2)
        else:
            return
        with ws:
            subscribed = False
            while not self._stop.is_set():
                try:
                    frame = ws.recv(timeout=0.5)
                except TimeoutError:
                    continue
                if isinstance(frame, str):
                    op = json.loads(frame)
                    if op["op"] == "advertise" and not subscribed:
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                            {"id": k + 1, "channelId": ch["id"]} for k, ch in enumerate(op["channels"])]}))
                        subscribed = True
                elif frame[0] == 0x01:
                    json.loads(frame[13:])          # decoded, as a page would
                    self.summary["messages"] += 1
                    self.summary["connected"] = True


def view_trials(bench, args, results: dict) -> None:
    """Without the view, then with it and a browser: ``results['view_trials']`` (see the module notes)."""
    trials = []
    for view in (None, "browser"):
        label = "with the view and a browser" if view else "without the view"
        bench.log(f"view: graph {label}, {args.view_rate:,.0f} S/s, 1024 blocks, {args.view_s:.0f} s")
        r = bench.streaming_trial("view" if view else "graph", args.view_rate, 1024, args.view_s,
                                  warmup_s=args.latency_warmup_s, view=view)
        trials.append(r)
        bench.log(f"view ({label}): {'PASS' if r.ok else 'FAIL'} ({r.reason}); view cpu "
                  f"{r.cpu_percent.get('live_view')} %; watcher {r.view}")
    results["view_trials"] = [dataclasses.asdict(t) for t in trials]
