"""The live view's page over HTTP: the built bundle's files and ``config.json``, nothing else.

A thread of its own serves them (:class:`PageServer`); which file a request names and its
Content-Type are the pure :func:`piezo_bringup.live_view.page_file_for` and
:func:`~piezo_bringup.live_view.content_type_for`.
"""

from __future__ import annotations

import http.server
import json
import os
import socket
import threading
from pathlib import Path

from piezo_bringup.live_view import PAGE_CONFIG, content_type_for, page_file_for

__all__ = ["PAGE_FILES", "PageServer", "page_folder"]

#: What the build puts in the bundle's folder (web/dist): the page asks for these.
PAGE_FILES = ("index.html", "bundle.js", "bundle.css", "style.css")


def page_folder() -> Path:
    """The installed bundle of the page (``PIEZO_VIEW_PAGE_DIR`` overrides it, e.g. for a page being edited)."""
    if os.environ.get("PIEZO_VIEW_PAGE_DIR"):
        return Path(os.environ["PIEZO_VIEW_PAGE_DIR"])
    from ament_index_python.packages import get_package_share_directory
    return Path(get_package_share_directory("piezo_bringup")) / "web"


class PageServer:
    """The page's HTTP server in a thread: the bundle's files (read at start) and ``config.json``, nothing else."""

    def __init__(self, host: str, port: int, folder: Path, config: dict):
        files = {}
        if folder.is_dir():
            files = {f.name: f.read_bytes() for f in folder.iterdir() if f.is_file()}
        self.files = files
        self.built = all(name in files for name in PAGE_FILES)
        files[PAGE_CONFIG] = json.dumps(config).encode()
        missing = (b"The live view's page was not built: run `make build` with node and npm installed "
                   b"(the Foxglove WebSocket server runs all the same).\n")
        served = self

        class Handler(http.server.BaseHTTPRequestHandler):
            server_version = "piezo-live-view"

            def do_GET(self):  # noqa: N802 - the name http.server calls
                self._answer(body=True)

            def do_HEAD(self):  # noqa: N802
                self._answer(body=False)

            def _answer(self, body: bool) -> None:
                # Not built: the page's own names answer 503 with the reason, anything else 404.
                name = page_file_for(self.path, served.files if served.built else [*served.files, *PAGE_FILES])
                if name is None:
                    code, data, kind = 404, b"not found\n", "text/plain; charset=utf-8"
                elif not served.built and name != PAGE_CONFIG:
                    code, data, kind = 503, missing, "text/plain; charset=utf-8"
                else:
                    code, data, kind = 200, served.files[name], content_type_for(name)
                served.requests += 1
                self.send_response(code)
                self.send_header("Content-Type", kind)
                self.send_header("Content-Length", str(len(data)))
                self.send_header("Cache-Control", "no-store")
                self.end_headers()
                if body:
                    self.wfile.write(data)

            def log_message(self, format, *args):  # noqa: A002 - quiet: no line per request
                pass

        self.requests = 0
        server_class = http.server.ThreadingHTTPServer
        if ":" in host:          # an IPv6 address (::1)
            server_class = type("ThreadingHTTPServer6", (server_class,), {"address_family": socket.AF_INET6})
        self.httpd = server_class((host, port), Handler)
        self.httpd.daemon_threads = True
        self.port = self.httpd.server_address[1]
        self.thread = threading.Thread(target=self.httpd.serve_forever, name="live_view_page", daemon=True)
        self.thread.start()

    def stop(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
        self.thread.join(timeout=2.0)
