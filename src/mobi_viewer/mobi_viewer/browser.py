"""Headless Chromium (Debian's ``chromium``) driven over the Chrome DevTools Protocol with the
``websockets`` client: open a page, evaluate JavaScript, collect console errors, take a PNG
screenshot. Used by the status page's test and for the docs' figure:

    python -m mobi_viewer.browser http://127.0.0.1:8766/ --out status_page.png
"""
from __future__ import annotations

import base64
import json
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--disable-default-apps", "--disable-extensions", "--mute-audio", "--hide-scrollbars",
         "--remote-debugging-address=127.0.0.1", "--remote-debugging-port=0"]


def find_chromium() -> str | None:
    for name in ("chromium", "chromium-browser"):
        p = shutil.which(name)
        if p:
            return p
    return None


class Browser:
    """One headless Chromium with a fresh profile; ``page()`` is its first tab over CDP."""

    def __init__(self, width: int = 1280, height: int = 800, timeout: float = 30.0):
        exe = find_chromium()
        if exe is None:
            raise FileNotFoundError("chromium is not installed (scripts/setup installs Debian's package)")
        self.profile = tempfile.mkdtemp(prefix="mobi-chromium-")
        self.proc = subprocess.Popen([exe, *FLAGS, f"--user-data-dir={self.profile}", f"--window-size={width},{height}",
                                      "about:blank"], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.PIPE, start_new_session=True)
        port_file = Path(self.profile) / "DevToolsActivePort"
        deadline = time.monotonic() + timeout
        while not (port_file.exists() and len(port_file.read_text().split()) >= 2):
            if self.proc.poll() is not None:
                err = self.proc.stderr.read().decode(errors="replace")[-2000:] if self.proc.stderr else ""
                raise RuntimeError(f"chromium exited with {self.proc.returncode}: {err}")
            if time.monotonic() > deadline:
                self.close()
                raise TimeoutError(f"chromium did not open its DevTools port within {timeout:g} s")
            time.sleep(0.05)
        self.port = int(port_file.read_text().split()[0])
        self.timeout = timeout

    def page(self) -> "Page":
        import urllib.request
        deadline = time.monotonic() + self.timeout
        while True:
            with urllib.request.urlopen(f"http://127.0.0.1:{self.port}/json/list", timeout=5) as r:
                targets = [t for t in json.loads(r.read()) if t.get("type") == "page"]
            if targets:
                return Page(targets[0]["webSocketDebuggerUrl"], self.timeout)
            if time.monotonic() > deadline:
                raise TimeoutError("chromium has no page target")
            time.sleep(0.05)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        if self.proc.stderr:
            self.proc.stderr.close()
        shutil.rmtree(self.profile, ignore_errors=True)

    def __enter__(self) -> "Browser":
        return self

    def __exit__(self, *a) -> None:
        self.close()


class Page:
    """A CDP session on one tab: ``call(method, **params)``; console errors and uncaught
    exceptions are collected in ``errors`` by a reader thread."""

    def __init__(self, ws_url: str, timeout: float):
        from websockets.sync.client import connect
        self.ws = connect(ws_url, legacy=True, max_size=None, open_timeout=timeout)
        self.timeout = timeout
        self._id = 0
        self._lock = threading.Lock()
        self._replies: dict[int, dict] = {}
        self._cv = threading.Condition()
        self.errors: list[str] = []
        self.console: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self.call("Runtime.enable")
        self.call("Log.enable")
        self.call("Page.enable")

    def _read(self) -> None:
        try:
            for raw in self.ws:
                msg = json.loads(raw)
                if "id" in msg:
                    with self._cv:
                        self._replies[msg["id"]] = msg
                        self._cv.notify_all()
                    continue
                m, p = msg.get("method"), msg.get("params", {})
                if m == "Runtime.consoleAPICalled":
                    text = " ".join(str(a.get("value", a.get("description", ""))) for a in p.get("args", []))
                    self.console.append(f"{p.get('type')}: {text}")
                    if p.get("type") in ("error", "assert"):
                        self.errors.append(f"console.{p.get('type')}: {text}")
                elif m == "Runtime.exceptionThrown":
                    d = p.get("exceptionDetails", {})
                    self.errors.append(f"exception: {d.get('text')} {d.get('exception', {}).get('description', '')}")
                elif m == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
                    e = p["entry"]
                    self.errors.append(f"log: {e.get('text')} {e.get('url', '')}")
        except Exception:  # noqa: BLE001 - the socket closed
            pass

    def call(self, method: str, **params) -> dict:
        with self._lock:
            self._id += 1
            i = self._id
        self.ws.send(json.dumps({"id": i, "method": method, "params": params}))
        deadline = time.monotonic() + self.timeout
        with self._cv:
            while i not in self._replies:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"CDP {method}: no reply within {self.timeout:g} s")
                self._cv.wait(left)
            reply = self._replies.pop(i)
        if "error" in reply:
            raise RuntimeError(f"CDP {method}: {reply['error']}")
        return reply.get("result", {})

    def navigate(self, url: str) -> None:
        self.call("Page.navigate", url=url)

    def eval(self, expression: str):
        r = self.call("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in r:
            raise RuntimeError(f"page: {expression}: {r['exceptionDetails'].get('text')}")
        return r.get("result", {}).get("value")

    def wait_for(self, expression: str, timeout: float, what: str, poll: float = 0.05):
        """Evaluate ``expression`` until it is truthy (bounded); returns its value."""
        deadline = time.monotonic() + timeout
        while True:
            v = self.eval(expression)
            if v:
                return v
            if time.monotonic() > deadline:
                raise TimeoutError(f"page: {what}: not within {timeout:g} s ({expression})")
            time.sleep(poll)

    def screenshot(self, path: str | Path) -> Path:
        data = self.call("Page.captureScreenshot", format="png")["data"]
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(base64.b64decode(data))
        return path

    def close(self) -> None:
        self.ws.close()


def main(argv=None) -> int:
    import argparse
    ap = argparse.ArgumentParser(prog="python -m mobi_viewer.browser", description=__doc__.splitlines()[0])
    ap.add_argument("url", nargs="?", default="http://127.0.0.1:8766/")
    ap.add_argument("--out", default="status_page.png")
    ap.add_argument("--wait", type=float, default=3.0, help="seconds to let the page draw")
    a = ap.parse_args(argv)
    with Browser() as b:
        p = b.page()
        p.navigate(a.url)
        time.sleep(a.wait)
        print(json.dumps(p.eval("JSON.stringify(window.mobiState || null)")))
        print(f"screenshot: {p.screenshot(a.out)}")
        for e in p.errors:
            print(f"page error: {e}", file=sys.stderr)
        p.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
