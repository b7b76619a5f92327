"""Process supervision: every node its own process, its output prefixed and logged, its exit
reported, restarted when its profile says so, and everything stopped in order.

One single-threaded event loop (``selectors``) waits on three kinds of events and nothing else:
a child's output pipe (stdout and stderr merged) has data, a child exited (a Linux pidfd becomes
readable), a signal arrived (``signal.set_wakeup_fd``); timers (restart delays, escalation
deadlines, ``--duration``) bound the wait. No polling.

Each child runs in its own session (``start_new_session``: its own process group, so a Ctrl-C
on the terminal reaches only the launcher, and a group signal reaches the node's own children)
and with ``PR_SET_PDEATHSIG`` = SIGTERM, so even a launcher killed with SIGKILL takes its nodes
with it. Stopping goes through the nodes in reverse start order, after the nodes named in
``stop_first`` (the lockstep simulator: the clock stops before the nodes it waits for go away, so
it never reports a participant that is only shutting down as late); for each: SIGINT to its group,
wait ``sigint_timeout``; SIGTERM, wait ``sigterm_timeout``; SIGKILL, wait ``sigkill_timeout``; a
final SIGKILL to any process left in its group. A node *failed* when it exited on its own with a
nonzero code or a signal, or when it had to be killed at shutdown (it ignored SIGINT and SIGTERM),
or exited nonzero while stopping. The launcher's exit code is 0 when no node failed, else 1.

The run directory holds ``<node>.log`` per node (every start appended, with a header line),
``launcher.log`` and ``run.yaml`` (rewritten atomically on every change: nodes, pids, exits,
restarts, and at the end the exit code and the failed nodes).
"""
from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import datetime as _dt
import errno
import os
import select
import selectors
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import IO, Any

import yaml

from .profile import ResolvedNode, StopSettings, node_command, unused_param_files

EXIT_OK = 0
EXIT_NODE_FAILED = 1
EXIT_USAGE = 2

_PR_SET_PDEATHSIG = 1
try:
    _LIBC = ctypes.CDLL(None, use_errno=True)
except OSError:  # pragma: no cover - not Linux
    _LIBC = None


def signal_name(sig: int) -> str:
    try:
        return signal.Signals(sig).name
    except ValueError:
        return f"signal {sig}"


def describe_exit(returncode: int) -> str:
    """``exit code 3`` or ``killed by signal 9 (SIGKILL), exit code -9``."""
    if returncode < 0:
        return f"killed by signal {-returncode} ({signal_name(-returncode)}), exit code {returncode}"
    return f"exit code {returncode}"


def pids_in_group(pgid: int) -> list[int]:
    """Live (non-zombie) processes whose process group is ``pgid``, read from /proc."""
    out = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat", "rb") as fh:
                stat = fh.read().decode("utf-8", "replace")
        except OSError:
            continue
        # pid (comm) state ppid pgrp ...; comm may contain spaces and parentheses
        rest = stat[stat.rfind(")") + 2:].split()
        if len(rest) >= 3 and rest[0] not in ("Z", "X") and int(rest[2]) == pgid:
            out.append(int(entry))
    return out


def wait_pid_gone(pid: int, timeout: float) -> bool:
    """Wait (bounded) for any process ``pid`` to exit, on a pidfd; True when it is gone."""
    try:
        fd = os.pidfd_open(pid)
    except ProcessLookupError:
        return True
    try:
        return bool(select.select([fd], [], [], timeout)[0])
    finally:
        os.close(fd)


def _now_iso() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="milliseconds")


@dataclasses.dataclass
class Exit:
    pid: int
    returncode: int
    at: str
    during: str                    # "run" | "shutdown"
    failed: bool
    escalation: str = "none"       # signal that finally stopped it at shutdown

    def as_dict(self) -> dict:
        d = {"pid": self.pid, "exit_code": self.returncode, "at": self.at,
             "during": self.during, "failed": self.failed}
        if self.returncode < 0:
            d["signal"] = signal_name(-self.returncode)
        if self.during == "shutdown":
            d["stopped_by"] = self.escalation
        return d


class Child:
    """One node's supervised process (and its restarts)."""

    def __init__(self, rn: ResolvedNode, cmd: list[str], log_path: Path):
        self.rn = rn
        self.spec = rn.spec
        self.name = rn.spec.name
        self.cmd = cmd
        self.log_path = log_path
        self.proc: subprocess.Popen | None = None
        self.pidfd: int | None = None
        self.pgid: int | None = None
        self.starts = 0
        self.restarts = 0
        self.exits: list[Exit] = []
        self.state = "pending"     # pending|running|restart_wait|exited|failed|stopped
        self.restart_at: float | None = None
        self.buf = b""
        self.log: IO[bytes] | None = None
        self.all_pids: list[int] = []
        # shutdown escalation of this child
        self.stop_phase: str | None = None   # SIGINT|SIGTERM|SIGKILL|done
        self.stop_deadline: float | None = None

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.returncode is None

    def summary(self) -> dict:
        return {
            "module": self.spec.module,
            "host": self.spec.host,
            "command": self.cmd,
            "log": self.log_path.name,
            "state": self.state,
            "pid": self.pid,
            "pgid": self.pgid,
            "pids": list(self.all_pids),
            "starts": self.starts,
            "restarts": self.restarts,
            "restart_policy": self.spec.restart,
            "max_restarts": self.spec.max_restarts,
            "exit_code": self.exits[-1].returncode if self.exits else None,
            "exits": [e.as_dict() for e in self.exits],
            "failed": any(e.failed for e in self.exits),
        }


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP, raised where the main thread is, so ``finally`` blocks stop children."""


@contextlib.contextmanager
def terminate_as_interrupt():
    """Within: SIGTERM and SIGHUP raise :class:`Terminated` (a KeyboardInterrupt), as SIGINT does,
    so a tool that owns child processes (a demo's launcher, an experiment's demo) stops them in
    its ``finally`` instead of dying and leaving them running (``timeout``, a CI job's cancel)."""
    def handler(signum, frame):
        raise Terminated(signal_name(signum))
    old = {sig: signal.signal(sig, handler) for sig in (signal.SIGTERM, signal.SIGHUP)}
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


def stop_launched(launcher: "subprocess.Popen", timeout: float) -> None:
    """Stop a launcher a tool started in its own session: SIGINT, then SIGKILL to its process
    group after ``timeout`` seconds."""
    if launcher.poll() is not None:
        return
    launcher.send_signal(signal.SIGINT)
    try:
        launcher.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(launcher.pid, signal.SIGKILL)
        launcher.wait()


def child_preexec(parent_pid: int) -> None:
    """``preexec_fn`` of a child that must not outlive this process: it gets SIGTERM when this
    process dies, even by SIGKILL (PR_SET_PDEATHSIG); SIGINT and SIGTERM at their defaults."""
    _child_preexec(parent_pid)


def _child_preexec(parent_pid: int) -> None:  # runs in the forked child, before exec
    if _LIBC is not None:
        _LIBC.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    if os.getppid() != parent_pid:  # the launcher died before prctl took effect
        os._exit(111)
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


class Launcher:
    """Start, supervise and stop the nodes of a resolved profile.

    ``run()`` returns the exit code. ``console`` receives prefixed lines (``[base] ...``).
    """

    def __init__(self, nodes: list[ResolvedNode], run_dir: Path, env: dict[str, str],
                 stop: StopSettings = StopSettings(), duration: float | None = None,
                 console: IO[str] | None = None, python: str = sys.executable,
                 meta: dict[str, Any] | None = None, stop_first: tuple = ()):
        self.run_dir = Path(run_dir)
        self.stop_first = tuple(stop_first)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.env = dict(env)
        self.env.setdefault("PYTHONUNBUFFERED", "1")
        self.env.setdefault("RCUTILS_LOGGING_BUFFERED_STREAM", "0")
        self.env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
        self.env.setdefault("ROS_LOG_DIR", str(self.run_dir / "ros_log"))
        self.stop_settings = stop
        self.duration = duration
        self.console = console if console is not None else sys.stdout
        self.lockstep_summary: str | None = None      # the sim's lockstep account (RTF, waits)
        self.meta = dict(meta or {})
        self.children = [Child(rn, node_command(python, rn), self.run_dir / f"{rn.spec.name}.log")
                         for rn in nodes]
        self.launcher_log = open(self.run_dir / "launcher.log", "a", encoding="utf-8")
        self.sel = selectors.DefaultSelector()
        self.state = "starting"
        self.stop_reason: str | None = None
        self.stopping = False
        self.stop_queue: list[Child] = []
        self.signals_seen: list[int] = []
        self.started_at = time.monotonic()
        self.deadline: float | None = None
        self.exit_code: int | None = None
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)

    # --- output -------------------------------------------------------------------------

    def say(self, text: str) -> None:
        """Announce an event on the console and in launcher.log, after updating run.yaml (so a
        watcher that wakes on this line reads a summary that already holds the event)."""
        self.write_summary()
        line = f"[launcher] {text}"
        self.launcher_log.write(f"{_now_iso()} {text}\n")
        self.launcher_log.flush()
        self._console_write(line + "\n")

    def _console_write(self, text: str) -> None:
        try:
            self.console.write(text)
            self.console.flush()
        except (BrokenPipeError, ValueError, OSError):
            pass

    def _emit_lines(self, child: Child, data: bytes, final: bool = False) -> None:
        child.buf += data
        *lines, child.buf = child.buf.split(b"\n")
        if final and child.buf:
            lines.append(child.buf)
            child.buf = b""
        for raw in lines:
            text = raw.decode("utf-8", "replace").rstrip("\r")
            self._console_write(f"[{child.name}] {text}\n")
            i = text.find("]: lockstep: ")
            if i >= 0 and "real-time factor" in text:   # the simulator's account at its exit
                self.lockstep_summary = f"{child.name}: {text[i + 3:]}"

    # --- run.yaml ------------------------------------------------------------------------

    def write_summary(self) -> None:
        data = {
            "format": "mobi_run/1",
            **self.meta,
            "run_dir": str(self.run_dir),
            "launcher_pid": os.getpid(),
            "state": self.state,
            "stop_reason": self.stop_reason,
            "node_order": [c.name for c in self.children],
            "nodes": {c.name: c.summary() for c in self.children},
            "failed": [c.name for c in self.children if any(e.failed for e in c.exits)],
            "exit_code": self.exit_code,
            "lockstep": self.lockstep_summary,
            "updated": _now_iso(),
        }
        tmp = self.run_dir / ".run.yaml.tmp"
        tmp.write_text(yaml.safe_dump(data, sort_keys=False, width=1 << 16))
        os.replace(tmp, self.run_dir / "run.yaml")

    # --- starting ------------------------------------------------------------------------

    def _start(self, child: Child) -> bool:
        child.starts += 1
        if child.log is None:
            child.log = open(child.log_path, "ab")
        header = f"--- {_now_iso()} start {child.starts}: {' '.join(child.cmd)}\n"
        child.log.write(header.encode())
        child.log.flush()
        try:
            proc = subprocess.Popen(child.cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, env=self.env, cwd=str(self.run_dir),
                                    start_new_session=True,
                                    preexec_fn=lambda p=os.getpid(): _child_preexec(p))
        except OSError as e:
            self.say(f"{child.name}: cannot start {child.cmd[0]}: {e}")
            child.exits.append(Exit(pid=-1, returncode=127, at=_now_iso(), during="run", failed=True))
            child.state = "failed"
            return False
        child.proc = proc
        child.pgid = proc.pid
        child.all_pids.append(proc.pid)
        child.state = "running"
        child.pidfd = os.pidfd_open(proc.pid)
        assert proc.stdout is not None
        os.set_blocking(proc.stdout.fileno(), False)
        self.sel.register(proc.stdout, selectors.EVENT_READ, ("out", child))
        self.sel.register(child.pidfd, selectors.EVENT_READ, ("exit", child))
        self.say(f"started {child.name} (pid {proc.pid}): python -m {child.spec.module}")
        return True

    # --- events --------------------------------------------------------------------------

    def _on_output(self, child: Child, stream: IO[bytes]) -> None:
        try:
            data = os.read(stream.fileno(), 65536)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            self.sel.unregister(stream)
            stream.close()
            self._emit_lines(child, b"", final=True)
            return
        if child.log is not None:
            child.log.write(data)
            child.log.flush()
        self._emit_lines(child, data)

    def _drain(self, child: Child) -> None:
        proc = child.proc
        if proc is None or proc.stdout is None or proc.stdout.closed:
            return
        try:
            self.sel.get_key(proc.stdout)
        except KeyError:
            return
        # the process has exited; its pipe may still hold the last lines (or a grandchild keeps it open)
        while True:
            try:
                data = os.read(proc.stdout.fileno(), 65536)
            except BlockingIOError:
                break
            except OSError:
                data = b""
            if not data:
                self.sel.unregister(proc.stdout)
                proc.stdout.close()
                break
            if child.log is not None:
                child.log.write(data)
                child.log.flush()
            self._emit_lines(child, data)
        self._emit_lines(child, b"", final=True)

    def _on_exit(self, child: Child) -> None:
        proc = child.proc
        assert proc is not None
        try:
            rc = proc.wait(timeout=0)
        except subprocess.TimeoutExpired:
            return
        if child.pidfd is not None:
            self.sel.unregister(child.pidfd)
            os.close(child.pidfd)
            child.pidfd = None
        self._drain(child)
        leftovers = pids_in_group(child.pgid) if child.pgid else []
        if leftovers:
            self.say(f"{child.name}: killing {len(leftovers)} process(es) left in its group: {leftovers}")
            self._killpg(child, signal.SIGKILL)
            for pid in leftovers:
                wait_pid_gone(pid, self.stop_settings.sigkill_timeout)
        if self.stopping and child.stop_phase is not None:
            escalation = child.stop_phase
            failed = escalation == "SIGKILL" or rc not in (0, -signal.SIGINT, -signal.SIGTERM)
            child.exits.append(Exit(proc.pid, rc, _now_iso(), "shutdown", failed, escalation))
            child.state = "failed" if failed else "stopped"
            child.stop_phase = "done"
            note = f" after {escalation}" if escalation != "SIGINT" else ""
            self.say(f"{child.name} (pid {proc.pid}) stopped{note}: {describe_exit(rc)}"
                     + (" - FAILED to stop cleanly" if failed else ""))
            self.write_summary()
            return
        failed = rc != 0
        child.exits.append(Exit(proc.pid, rc, _now_iso(), "shutdown" if self.stopping else "run", failed))
        if not failed:
            child.state = "exited"
            self.say(f"{child.name} (pid {proc.pid}) exited: {describe_exit(rc)}")
        else:
            child.state = "failed"
            self.say(f"{child.name} (pid {proc.pid}) FAILED: {describe_exit(rc)}")
        if self.stopping:
            self.write_summary()
            return
        if failed and child.spec.restart == "on-failure":
            if child.restarts < child.spec.max_restarts:
                child.state = "restart_wait"
                child.restart_at = time.monotonic() + child.spec.restart_delay
                self.say(f"restarting {child.name} in {child.spec.restart_delay:g} s "
                         f"(restart {child.restarts + 1} of {child.spec.max_restarts})")
            else:
                self.say(f"{child.name}: not restarting, {child.spec.max_restarts} restart(s) used up")
        self.write_summary()
        if child.state != "restart_wait" and child.spec.required:
            self.begin_stop(f"required node {child.name} ended ({describe_exit(rc)})")

    def _on_signal(self) -> None:
        try:
            data = os.read(self._wake_r, 512)
        except BlockingIOError:
            return
        for b in data:
            sig = int(b)
            self.signals_seen.append(sig)
            if not self.stopping:
                self.begin_stop(f"received {signal_name(sig)}")
            else:
                self.say(f"received {signal_name(sig)} again: escalating now")
                for c in self.stop_queue[:1]:
                    if c.stop_deadline is not None:
                        c.stop_deadline = time.monotonic()

    # --- stopping ------------------------------------------------------------------------

    def _killpg(self, child: Child, sig: int) -> None:
        if child.pgid is None:
            return
        try:
            os.killpg(child.pgid, sig)
        except ProcessLookupError:
            pass
        except PermissionError as e:  # pragma: no cover
            self.say(f"{child.name}: cannot send {signal_name(sig)}: {e}")

    def begin_stop(self, reason: str) -> None:
        if self.stopping:
            return
        self.stopping = True
        self.stop_reason = reason
        self.state = "stopping"
        running = [c.name for c in reversed(self.children) if c.alive]
        self.say(f"stopping ({reason}): " + (", ".join(running) if running else "no node running"))
        for c in self.children:
            if c.state == "restart_wait":
                c.state = "failed"
                c.restart_at = None
        first = [c for name in self.stop_first for c in self.children if c.name == name]
        self.stop_queue = first + [c for c in reversed(self.children) if c not in first]
        self.write_summary()

    def _advance_stop(self) -> None:
        """Move the shutdown escalation forward (called on every loop iteration)."""
        st = self.stop_settings
        now = time.monotonic()
        while self.stop_queue:
            c = self.stop_queue[0]
            if not c.alive:   # never started, or its exit was recorded already
                self.stop_queue.pop(0)
                continue
            if c.stop_phase is None:
                c.stop_phase = "SIGINT"
                c.stop_deadline = now + st.sigint_timeout
                self._killpg(c, signal.SIGINT)
                return
            if now < (c.stop_deadline or 0.0):
                return
            if c.stop_phase == "SIGINT":
                self.say(f"{c.name} (pid {c.pid}) still running {st.sigint_timeout:g} s after SIGINT: SIGTERM")
                c.stop_phase = "SIGTERM"
                c.stop_deadline = now + st.sigterm_timeout
                self._killpg(c, signal.SIGTERM)
                return
            if c.stop_phase == "SIGTERM":
                self.say(f"{c.name} (pid {c.pid}) still running {st.sigterm_timeout:g} s after SIGTERM: SIGKILL")
                c.stop_phase = "SIGKILL"
                c.stop_deadline = now + st.sigkill_timeout
                self._killpg(c, signal.SIGKILL)
                return
            # SIGKILL did not take within its wait (uninterruptible sleep?): give up on it
            self.say(f"{c.name} (pid {c.pid}) survived SIGKILL for {st.sigkill_timeout:g} s; giving up on it")
            c.exits.append(Exit(c.pid or -1, -signal.SIGKILL, _now_iso(), "shutdown", True, "SIGKILL"))
            c.state = "failed"
            c.stop_phase = "done"
            self.stop_queue.pop(0)

    # --- main loop -----------------------------------------------------------------------

    def _next_timeout(self) -> float | None:
        times = []
        if self.deadline is not None and not self.stopping:
            times.append(self.deadline)
        for c in self.children:
            if c.state == "restart_wait" and c.restart_at is not None:
                times.append(c.restart_at)
        if self.stopping and self.stop_queue and self.stop_queue[0].stop_deadline is not None:
            times.append(self.stop_queue[0].stop_deadline)
        if not times:
            return None
        return max(0.0, min(times) - time.monotonic())

    def _install_signals(self) -> dict:
        old = {}

        def handler(signum, frame):  # only wakes the loop (set_wakeup_fd writes the number)
            pass

        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            old[sig] = signal.signal(sig, handler)
        old["wakeup"] = signal.set_wakeup_fd(self._wake_w, warn_on_full_buffer=False)
        self.sel.register(self._wake_r, selectors.EVENT_READ, ("signal", None))
        return old

    def _restore_signals(self, old: dict) -> None:
        signal.set_wakeup_fd(old.pop("wakeup"))
        for sig, h in old.items():
            signal.signal(sig, h)

    def run(self) -> int:
        old = self._install_signals()
        try:
            return self._run()
        finally:
            self._emergency_cleanup()
            self._restore_signals(old)
            for c in self.children:
                if c.log is not None:
                    c.log.close()
            self.launcher_log.close()
            self.sel.close()
            os.close(self._wake_r)
            os.close(self._wake_w)

    def _run(self) -> int:
        self.say(f"run directory {self.run_dir}")
        for c in self.children:
            for f in unused_param_files(c.rn):
                self.say(f"warning: {c.name}: parameter file {f} has no section '{c.name}:' or '/**:' "
                         f"(its parameters do not reach this node)")
        for c in self.children:
            if self.stopping:
                break
            if not self._start(c):
                if c.spec.required:
                    self.begin_stop(f"required node {c.name} could not start")
            self._poll_events(0.0)   # handle a signal or an instant death between starts
        if not self.stopping:
            self.state = "running"
            self.say(f"all {len(self.children)} nodes started: "
                     + ", ".join(f"{c.name} (pid {c.pid})" for c in self.children))
            if self.duration is not None:
                self.deadline = time.monotonic() + self.duration
            self.write_summary()
        while True:
            if self.stopping:
                self._advance_stop()
                if not self.stop_queue and not any(c.alive for c in self.children):
                    break
            else:
                if self.deadline is not None and time.monotonic() >= self.deadline:
                    self.begin_stop(f"duration of {self.duration:g} s reached")
                    continue
                now = time.monotonic()
                for c in self.children:
                    if c.state == "restart_wait" and c.restart_at is not None and now >= c.restart_at:
                        c.restart_at = None
                        c.restarts += 1
                        self._start(c)
                        self.write_summary()
                if not any(c.alive or c.state == "restart_wait" for c in self.children):
                    self.begin_stop("every node has ended")
                    continue
            self._poll_events(self._next_timeout())
        return self._finish()

    def _poll_events(self, timeout: float | None) -> None:
        try:
            events = self.sel.select(timeout)
        except InterruptedError:  # pragma: no cover - PEP 475 retries
            return
        for key, _ in events:
            kind, child = key.data
            if kind == "out":
                self._on_output(child, key.fileobj)
            elif kind == "exit":
                self._on_exit(child)
            elif kind == "signal":
                self._on_signal()

    def _finish(self) -> int:
        failed = [c for c in self.children if any(e.failed for e in c.exits)]
        self.exit_code = EXIT_NODE_FAILED if failed else EXIT_OK
        self.state = "stopped"
        for c in failed:
            bad = [e for e in c.exits if e.failed]
            self.say(f"node {c.name} failed {len(bad)} time(s): "
                     + "; ".join(f"pid {e.pid} {describe_exit(e.returncode)}"
                                 + (f" (needed {e.escalation})" if e.during == "shutdown" else "")
                                 for e in bad))
        if self.lockstep_summary:
            self.say(self.lockstep_summary)
        self.write_summary()
        self.say(f"stopped; exit code {self.exit_code}"
                 + (f" (failed: {', '.join(c.name for c in failed)})" if failed else " (no node failed)"))
        return self.exit_code

    def _emergency_cleanup(self) -> None:
        """If the loop raised, still leave nothing behind."""
        for c in self.children:
            if c.alive:
                self._killpg(c, signal.SIGKILL)
                try:
                    c.proc.wait(timeout=self.stop_settings.sigkill_timeout)
                except subprocess.TimeoutExpired:
                    pass
            if c.pgid is not None:
                left = pids_in_group(c.pgid)
                if left:
                    self._killpg(c, signal.SIGKILL)
                    for pid in left:
                        wait_pid_gone(pid, self.stop_settings.sigkill_timeout)
            if c.pidfd is not None:
                try:
                    os.close(c.pidfd)
                except OSError as e:
                    if e.errno != errno.EBADF:
                        raise
                c.pidfd = None
