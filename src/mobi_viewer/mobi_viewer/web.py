"""The status page's HTTP server (standard library only): the page and its live feed, on localhost.

Routes:
  ``/``            the page (static/status.html: HTML, JS and a canvas, no external asset)
  ``/state.json``  the live state (ViewModel.page_state) once (the first request after 3 s
                   without a look waits for the node's next sample, at most 3 periods)
  ``/map.json``    the map (ViewModel.page_map) once
  ``/events``      Server-Sent Events: ``state`` at most ``rate`` times a second while something
                   changed (a comment line every second otherwise), ``map`` whenever a new map came
"""
from __future__ import annotations

import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

from .model import ViewModel

PAGE = Path(__file__).with_name("static") / "status.html"


class _Cache:
    """The JSON of the latest state and map, built once per version (every SSE client shares it)."""

    def __init__(self, model: ViewModel):
        self.model = model
        self.lock = threading.Lock()
        self.state = (-1, "")
        self.map = (-1, "")

    def state_json(self) -> tuple[int, str]:
        with self.lock:
            v = self.model.version
            if v != self.state[0]:
                self.state = (v, json.dumps(self.model.page_state(), separators=(",", ":")))
            return self.state

    def map_json(self) -> tuple[int, str]:
        with self.lock:
            v = self.model.map_version
            if v != self.map[0]:
                self.map = (v, json.dumps(self.model.page_map(), separators=(",", ":")))
            return self.map


class StatusServer:
    """Serves the page for ``model`` on ``host:port`` (port 0: any free one) in daemon threads."""

    def __init__(self, model: ViewModel, host: str, port: int, rate: float = 10.0, title: str = "Mobi"):
        self.model = model
        self.cache = _Cache(model)
        self.period = 1.0 / max(0.5, float(rate))
        self.stop_event = threading.Event()
        self.clients = 0
        self.last_request = -1e9        # time.monotonic() of the last request (a look at the page)
        page = PAGE.read_text(encoding="utf-8").replace("{{TITLE}}", title)
        outer = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, fmt, *args):      # the node logs; no stderr line per request
                pass

            def _send(self, code: int, body: bytes, ctype: str) -> None:
                self.send_response(code)
                self.send_header("Content-Type", ctype)
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Cache-Control", "no-store")
                self.end_headers()
                self.wfile.write(body)

            def do_GET(self):  # noqa: N802 - the standard library's name
                path = self.path.split("?", 1)[0]
                fresh = not outer.watched()      # the first look after a while: let the node sample once
                outer.last_request = time.monotonic()
                if fresh and path == "/state.json":
                    with outer.model.changed:
                        outer.model.changed.wait(3 * outer.period)
                if path in ("/", "/index.html"):
                    self._send(200, page.encode("utf-8"), "text/html; charset=utf-8")
                elif path == "/state.json":
                    self._send(200, outer.cache.state_json()[1].encode(), "application/json")
                elif path == "/map.json":
                    self._send(200, outer.cache.map_json()[1].encode(), "application/json")
                elif path == "/events":
                    outer._stream(self)
                elif path == "/favicon.ico":
                    self._send(204, b"", "image/x-icon")
                else:
                    self._send(404, b"not found\n", "text/plain")

        self.httpd = ThreadingHTTPServer((host, int(port)), Handler)
        self.httpd.daemon_threads = True
        self.port = self.httpd.server_address[1]
        self.host = host
        self.thread = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.25},
                                       name="status-page", daemon=True)

    def watched(self, within: float = 3.0) -> bool:
        """An event stream is open, or a request came in the last ``within`` seconds."""
        return self.clients > 0 or time.monotonic() - self.last_request < within

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/"

    def start(self) -> "StatusServer":
        self.thread.start()
        return self

    def _stream(self, h: BaseHTTPRequestHandler) -> None:
        h.send_response(200)
        h.send_header("Content-Type", "text/event-stream")
        h.send_header("Cache-Control", "no-store")
        h.send_header("Connection", "close")
        h.end_headers()
        h.close_connection = True
        self.clients += 1
        sent_state, sent_map = -1, -1
        try:
            h.wfile.write(b"retry: 1000\n\n")
            while not self.stop_event.is_set():
                mv, mjs = self.cache.map_json()
                if mv != sent_map:
                    h.wfile.write(b"event: map\ndata: " + mjs.encode() + b"\n\n")
                    sent_map = mv
                v, js = self.cache.state_json()
                if v != sent_state:
                    h.wfile.write(b"event: state\ndata: " + js.encode() + b"\n\n")
                    sent_state = v
                h.wfile.flush()
                t_next = time.monotonic() + self.period       # at most `rate` updates a second
                self.stop_event.wait(self.period)
                with self.model.changed:                       # then until something changes (1 s at most)
                    if self.model.version == sent_state and self.model.map_version == sent_map:
                        self.model.changed.wait(max(0.0, 1.0 - (time.monotonic() - t_next)))
                if self.model.version == sent_state and self.model.map_version == sent_map:
                    h.wfile.write(b": idle\n\n")
        except (BrokenPipeError, ConnectionResetError, OSError):
            pass                                               # the page went away
        finally:
            self.clients -= 1

    def close(self) -> None:
        self.stop_event.set()
        with self.model.changed:
            self.model.changed.notify_all()
        self.httpd.shutdown()
        self.httpd.server_close()
