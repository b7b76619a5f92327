"""Run the real launcher as a subprocess and watch it, for tests (no rclpy needed here).

:class:`LaunchedRun` starts ``python -m mobi_launch.cli launch PROFILE ...``, reads its console
in a thread (every line wakes the waiters), and offers bounded, event-driven waits:
``wait_for(predicate, timeout)`` re-checks ``predicate`` on every console line and when the
launcher exits; ``run_yaml()`` reads the machine-readable summary the launcher rewrites on every
change (so predicates over it are re-checked exactly when something happened). ``stop()`` sends
SIGINT and waits; :func:`leftover_processes` lists any process of the run still alive (read
from /proc, zombies count as gone); :func:`wait_gone` waits for a pid's exit on a pidfd.
"""
from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterable

import yaml

from .launcher import pids_in_group


def process_alive(pid: int) -> bool:
    """True while ``pid`` exists and is not a zombie (read from /proc, psutil-free)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            stat = fh.read().decode("utf-8", "replace")
    except OSError:
        return False
    state = stat[stat.rfind(")") + 2:].split()[0]
    return state not in ("Z", "X")


def wait_gone(pid: int, timeout: float) -> bool:
    """Wait until ``pid`` has exited (pidfd readiness, no polling); True when it is gone."""
    try:
        fd = os.pidfd_open(pid)
    except ProcessLookupError:
        return True
    try:
        ready, _, _ = select.select([fd], [], [], max(0.0, timeout))
        return bool(ready) or not process_alive(pid)
    finally:
        os.close(fd)


def leftover_processes(pids: Iterable[int], pgids: Iterable[int]) -> list[int]:
    """Processes among ``pids`` or in the groups ``pgids`` that are still alive."""
    alive = {p for p in pids if p and process_alive(p)}
    for g in pgids:
        if g:
            alive.update(pids_in_group(g))
    return sorted(alive)


def log_sections(runs: Iterable["LaunchedRun"], n: int = 40) -> list[tuple[str, str]]:
    """(title, text) report sections with the last ``n`` lines of every node's log of each run
    (for a pytest report of a failed test)."""
    out = []
    for run in runs:
        for title, text in run.log_tails(n):
            out.append((f"mobi run {run.run_dir.name}: {title} (last {n} lines)", text))
    return out


class LaunchedRun:
    """One launcher subprocess; see the module docstring."""

    def __init__(self, profile: str | Path, run_dir: Path, args: Iterable[str] = (),
                 env: dict[str, str] | None = None, python: str = sys.executable):
        self.profile = str(profile)
        self.run_dir = Path(run_dir)
        self.args = list(args)
        self.env = dict(os.environ if env is None else env)
        self.env["PYTHONUNBUFFERED"] = "1"
        self.python = python
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self.proc: subprocess.Popen | None = None
        self._reader: threading.Thread | None = None
        self.exit_code: int | None = None
        self._seen_pids: set[int] = set()
        self._seen_pgids: set[int] = set()

    # --- lifecycle ------------------------------------------------------------------------

    @property
    def argv(self) -> list[str]:
        return [self.python, "-m", "mobi_launch.cli", "launch", self.profile,
                "--run-dir", str(self.run_dir), *self.args]

    def start(self) -> "LaunchedRun":
        self.proc = subprocess.Popen(self.argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, env=self.env, start_new_session=True)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        return self

    def _read(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for raw in self.proc.stdout:
            line = raw.decode("utf-8", "replace").rstrip("\n")
            with self._cond:
                self.lines.append(line)
                if len(self.lines) > 20000:
                    del self.lines[:5000]
                self._cond.notify_all()
        self.proc.wait()
        with self._cond:
            self.exit_code = self.proc.returncode
            self._cond.notify_all()

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def running(self) -> bool:
        return self.proc is not None and self.exit_code is None

    # --- waiting --------------------------------------------------------------------------

    def wait_for(self, predicate: Callable[[], Any], timeout: float, what: str = "condition") -> Any:
        """Wait until ``predicate()`` is truthy; re-checked on each launcher line and at its exit."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                value = predicate()
                if value:
                    return value
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise TimeoutError(f"timed out after {timeout:.1f} s waiting for {what}\n"
                                       f"launcher console (last 30 lines):\n" + self.console_tail(30))
                self._cond.wait(remaining)

    def wait_line(self, needle: str, timeout: float, start: int = 0) -> str:
        """Wait for a launcher console line containing ``needle`` (from line index ``start``)."""
        def find():
            for line in self.lines[start:]:
                if needle in line:
                    return line
            return None
        return self.wait_for(find, timeout, f"launcher line containing {needle!r}")

    def wait_started(self, timeout: float) -> dict:
        """Wait until every node is started (or fail with the console if the launcher ends)."""
        def ok():
            if any("] all " in ln and "nodes started" in ln for ln in self.lines if ln.startswith("[launcher]")):
                return True
            if self.exit_code is not None:
                raise RuntimeError(f"the launcher exited with {self.exit_code} before starting every node:\n"
                                   + self.console_tail(40))
            return False
        self.wait_for(ok, timeout, "every node started")
        return self.run_yaml()

    def wait_exit(self, timeout: float) -> int:
        self.wait_for(lambda: self.exit_code is not None, timeout, "the launcher to exit")
        assert self.exit_code is not None
        return self.exit_code

    # --- the run's record -----------------------------------------------------------------

    def run_yaml(self) -> dict:
        path = self.run_dir / "run.yaml"
        try:
            data = yaml.safe_load(path.read_text()) or {}
        except (OSError, yaml.YAMLError):
            return {}
        for n in (data.get("nodes") or {}).values():
            self._seen_pids.update(p for p in n.get("pids") or [] if p)
            if n.get("pgid"):
                self._seen_pgids.add(n["pgid"])
        return data

    def node(self, name: str) -> dict:
        return (self.run_yaml().get("nodes") or {}).get(name) or {}

    def node_pid(self, name: str) -> int:
        pid = self.node(name).get("pid")
        if not pid:
            raise KeyError(f"node {name} has no pid in {self.run_dir / 'run.yaml'}")
        return int(pid)

    def signer(self, commander: str = "test"):
        """A command signer with the run's key (<run-dir>/command.key), for a test that commands the
        base of a profile with command authority (docs/authority.md)."""
        from mobi_common import authority
        return authority.Signer(authority.load_key(self.run_dir / "command.key"), commander)

    def kill_node(self, name: str, sig: int = signal.SIGKILL) -> int:
        pid = self.node_pid(name)
        os.kill(pid, sig)
        return pid

    def console_tail(self, n: int = 40) -> str:
        return "\n".join(self.lines[-n:])

    def log_tail(self, name: str, n: int = 40) -> str:
        path = self.run_dir / f"{name}.log"
        try:
            lines = path.read_text(errors="replace").splitlines()
        except OSError as e:
            return f"(no log: {e})"
        return "\n".join(lines[-n:])

    def log_tails(self, n: int = 40) -> list[tuple[str, str]]:
        """(title, text) of the last ``n`` lines of every node's log and of launcher.log."""
        names = list((self.run_yaml().get("nodes") or {}).keys())
        if not names:
            names = sorted(p.stem for p in self.run_dir.glob("*.log") if p.stem != "launcher")
        out = [(f"{name}.log", self.log_tail(name, n)) for name in names]
        out.append(("launcher.log", self.log_tail("launcher", n)))
        return out

    # --- stopping -------------------------------------------------------------------------

    def stop(self, timeout: float, sig: int = signal.SIGINT) -> int:
        """Signal the launcher (SIGINT) and wait for its exit code; SIGKILL it on timeout."""
        self.run_yaml()  # remember every pid for leftover checks
        if self.proc is None:
            return 0
        if self.exit_code is None:
            try:
                self.proc.send_signal(sig)
            except ProcessLookupError:
                pass
            try:
                return self.wait_exit(timeout)
            except TimeoutError:
                self.proc.kill()
                self.wait_exit(10.0)
                raise
        self.run_yaml()
        return self.exit_code  # type: ignore[return-value]

    def leftovers(self) -> list[int]:
        """Every process of this run (launcher, nodes, their groups) still alive."""
        self.run_yaml()
        pids = set(self._seen_pids)
        if self.proc is not None:
            pids.add(self.proc.pid)
        return leftover_processes(pids, self._seen_pgids)

    def close(self) -> None:
        if self._reader is not None:
            self._reader.join(timeout=5.0)
        if self.proc is not None and self.proc.stdout is not None:
            self.proc.stdout.close()
