"""Process supervision through the real launcher (a subprocess) with tiny throwaway children.

The children are plain Python programs written into the test's tmp dir (not ROS nodes): they
take the launcher's ``--ros-args -r __node:=NAME ...`` and report what happens to them. Every
wait is bounded and event-driven: launcher console lines (LaunchedRun.wait_for), pidfds
(wait_gone), the launcher's exit.
"""
from __future__ import annotations

import os
import signal
import textwrap
import time
from pathlib import Path

import pytest
import yaml

from mobi_launch.harness import LaunchedRun, process_alive, wait_gone

WAIT = 30.0  # [s] generous bound for anything on a loaded machine; tests finish far sooner

COMMON = '''
import os, signal, sys, time
NAME = next((a.split(":=", 1)[1] for a in sys.argv if a.startswith("__node:=")), "?")
def note(text):
    with open(os.environ["ORDER_FILE"], "a") as fh:
        fh.write(f"{NAME} {text} {time.monotonic():.6f}\\n")
'''

CHILDREN = {
    # waits; on SIGINT records it and exits 0
    "ok_child": COMMON + '''
print("ready", NAME, flush=True)
print("to stderr", file=sys.stderr, flush=True)
if os.environ.get("UP_FIFO"):         # tell late_fail_child it is up (blocks until it listens)
    open(os.environ["UP_FIFO"], "w").close()
try:
    while True:
        signal.pause()
except KeyboardInterrupt:
    note("SIGINT")
    print("bye", flush=True)
    sys.exit(0)
''',
    # fails at once with exit code 3
    "fail_child": COMMON + '''
print("failing", NAME, file=sys.stderr, flush=True)
sys.exit(3)
''',
    # fails with exit code 3 once node `a` (an ok_child with UP_FIFO) is up: a SIGINT that reaches a Python
    # child while it is still starting (site import) ends it with code 1, a failure
    "late_fail_child": COMMON + '''
open(os.environ["UP_FIFO"]).read()   # returns once node a has opened and closed the FIFO
print("failing", NAME, file=sys.stderr, flush=True)
sys.exit(3)
''',
    # ignores SIGINT; with `-p term_ok:=true` exits 0 on SIGTERM, else ignores it too
    "stubborn_child": COMMON + '''
term_ok = "term_ok:=true" in sys.argv
def on_int(s, f):
    note("SIGINT"); print("got SIGINT, ignoring it", flush=True)
def on_term(s, f):
    note("SIGTERM"); print("got SIGTERM", flush=True)
    if term_ok:
        sys.exit(0)
signal.signal(signal.SIGINT, on_int)
signal.signal(signal.SIGTERM, on_term)
print("ready", NAME, flush=True)
while True:
    signal.pause()
''',
    # starts a grandchild (same process group) that ignores SIGINT and SIGTERM, then behaves
    "spawner_child": COMMON + '''
import subprocess
g = subprocess.Popen([sys.executable, "-c",
    "import signal; signal.signal(signal.SIGINT, signal.SIG_IGN); "
    "signal.signal(signal.SIGTERM, signal.SIG_IGN); print('grandchild up', flush=True); signal.pause()"],
    stdout=subprocess.PIPE)
g.stdout.readline()
print("grandchild", g.pid, flush=True)
try:
    while True:
        signal.pause()
except KeyboardInterrupt:
    sys.exit(0)
''',
}


@pytest.fixture
def env(tmp_path):
    mods = tmp_path / "mods"
    mods.mkdir()
    for name, src in CHILDREN.items():
        (mods / f"{name}.py").write_text(textwrap.dedent(src))
    e = dict(os.environ)
    e["PYTHONPATH"] = str(mods) + (os.pathsep + e["PYTHONPATH"] if e.get("PYTHONPATH") else "")
    e["ORDER_FILE"] = str(tmp_path / "order.txt")
    return e


def write_profile(tmp_path: Path, nodes: list[dict], stop: dict | None = None) -> Path:
    data = {"format": "mobi_profile/1", "description": "supervision test",
            "stop": stop or {"sigint_timeout": 1.0, "sigterm_timeout": 1.0, "sigkill_timeout": 2.0},
            "nodes": [{"use_sim_time": False, **n} for n in nodes]}
    path = tmp_path / "profile.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def notes(tmp_path: Path) -> list[tuple[str, str, float]]:
    path = tmp_path / "order.txt"
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        name, what, t = line.split()
        out.append((name, what, float(t)))
    return out


@pytest.fixture
def runs():
    started: list[LaunchedRun] = []
    yield started
    for run in started:       # never leave a launcher behind, whatever the test did
        if run.running():
            run.proc.kill()
            run.wait_exit(WAIT)
        assert run.leftovers() == []
        run.close()


def launch(runs, tmp_path, profile, env, *args) -> LaunchedRun:
    run = LaunchedRun(profile, tmp_path / "run", args, env=env).start()
    runs.append(run)
    return run


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_clean_stop_in_reverse_order(tmp_path, env, runs, sig):
    prof = write_profile(tmp_path, [{"name": n, "module": "ok_child"} for n in ("a", "b", "c")])
    run = launch(runs, tmp_path, prof, env)
    summary = run.wait_started(WAIT)
    assert summary["node_order"] == ["a", "b", "c"]
    assert summary["state"] == "running"
    pids = {n: summary["nodes"][n]["pid"] for n in "abc"}
    for n in "abc":   # per-node prefix on the console, stdout and stderr both
        run.wait_line(f"[{n}] ready {n}", WAIT)
        run.wait_line(f"[{n}] to stderr", WAIT)
    code = run.stop(WAIT, sig)
    assert code == 0
    assert [(n, w) for n, w, _ in notes(tmp_path)] == [("c", "SIGINT"), ("b", "SIGINT"), ("a", "SIGINT")]
    final = run.run_yaml()
    assert final["state"] == "stopped" and final["exit_code"] == 0 and final["failed"] == []
    for n in "abc":
        rec = final["nodes"][n]
        assert rec["exits"] == [{"pid": pids[n], "exit_code": 0, "at": rec["exits"][0]["at"],
                                 "during": "shutdown", "failed": False, "stopped_by": "SIGINT"}]
        log = (run.run_dir / f"{n}.log").read_text()
        assert f"ready {n}" in log and "to stderr" in log and "bye" in log
        assert not process_alive(pids[n])
    assert "stopped; exit code 0" in (run.run_dir / "launcher.log").read_text()
    assert run.leftovers() == []


def test_lockstep_simulator_is_stopped_first(tmp_path, env, runs):
    """In lockstep the simulator waits for its participants: stopped after them (reverse start
    order) it would report each one late while it shuts down. It goes first; the rest in reverse
    order. With --no-lockstep the plain reverse order holds."""
    prof = write_profile(tmp_path, [{"name": n, "module": "ok_child"} for n in ("sim", "b", "c")])
    data = yaml.safe_load(prof.read_text())
    data.update(sim_node="sim", lockstep={"participants": ["b", "c"], "timeout": 2.0})
    prof.write_text(yaml.safe_dump(data, sort_keys=False))
    for extra, order in (((), ["sim", "c", "b"]), (("--no-lockstep",), ["c", "b", "sim"])):
        (tmp_path / "order.txt").unlink(missing_ok=True)
        run = LaunchedRun(prof, tmp_path / f"run{len(extra)}", extra, env=env).start()
        runs.append(run)
        run.wait_started(WAIT)
        for n in ("sim", "b", "c"):
            run.wait_line(f"[{n}] ready {n}", WAIT)
        assert run.stop(WAIT) == 0
        assert [n for n, w, _ in notes(tmp_path)] == order, extra


def test_failure_reported_and_restarted_then_exit_code_nonzero(tmp_path, env, runs):
    prof = write_profile(tmp_path, [
        {"name": "a", "module": "ok_child"},
        {"name": "b", "module": "fail_child", "restart": "on-failure", "max_restarts": 2,
         "restart_delay": 0.05}])
    run = launch(runs, tmp_path, prof, env)
    run.wait_line("b: not restarting, 2 restart(s) used up", WAIT)
    rec = run.node("b")
    assert rec["starts"] == 3 and rec["restarts"] == 2 and rec["state"] == "failed"
    assert [e["exit_code"] for e in rec["exits"]] == [3, 3, 3]
    assert all(e["failed"] and e["during"] == "run" for e in rec["exits"])
    assert len(set(rec["pids"])) == 3
    for pid in rec["pids"]:
        assert any(f"b (pid {pid}) FAILED: exit code 3" in ln for ln in run.lines)
    assert run.node("a")["state"] == "running"          # the others keep running
    assert run.stop(WAIT) == 1
    final = run.run_yaml()
    assert final["failed"] == ["b"] and final["exit_code"] == 1
    assert any("node b failed 3 time(s)" in ln for ln in run.lines)
    assert any("exit code 1 (failed: b)" in ln for ln in run.lines)
    log = (run.run_dir / "b.log").read_text()
    assert log.count("failing b") == 3 and log.count("start ") == 3


def test_killed_node_reported_with_signal_and_restarted(tmp_path, env, runs):
    prof = write_profile(tmp_path, [
        {"name": "a", "module": "ok_child", "restart": "on-failure", "max_restarts": 1, "restart_delay": 0.0},
        {"name": "b", "module": "ok_child"}])
    run = launch(runs, tmp_path, prof, env)
    run.wait_started(WAIT)
    run.wait_line("[a] ready a", WAIT)
    pid = run.kill_node("a", signal.SIGKILL)
    run.wait_for(lambda: run.node("a").get("starts") == 2 and run.node("a")["state"] == "running",
                 WAIT, "a restarted")
    rec = run.node("a")
    assert rec["exits"][0]["pid"] == pid
    assert rec["exits"][0]["exit_code"] == -9 and rec["exits"][0]["signal"] == "SIGKILL"
    assert rec["pid"] != pid and rec["restarts"] == 1
    assert any(f"a (pid {pid}) FAILED: killed by signal 9 (SIGKILL), exit code -9" in ln for ln in run.lines)
    assert run.stop(WAIT) == 1
    assert run.run_yaml()["failed"] == ["a"]


@pytest.mark.wall_clock
def test_escalation_sigint_sigterm_sigkill_with_bounded_waits(tmp_path, env, runs):
    t_int, t_term = 1.0, 1.0
    prof = write_profile(tmp_path, [
        {"name": "plain", "module": "ok_child"},
        {"name": "termable", "module": "stubborn_child", "parameters": {"term_ok": True}},
        {"name": "deaf", "module": "stubborn_child"}],
        stop={"sigint_timeout": t_int, "sigterm_timeout": t_term, "sigkill_timeout": 2.0})
    run = launch(runs, tmp_path, prof, env)
    summary = run.wait_started(WAIT)
    for n in ("plain", "termable", "deaf"):
        run.wait_line(f"[{n}] ready {n}", WAIT)
    deaf_pid = summary["nodes"]["deaf"]["pid"]
    t0 = time.monotonic()
    run.proc.send_signal(signal.SIGINT)
    assert wait_gone(deaf_pid, WAIT)
    t_dead = time.monotonic()
    code = run.wait_exit(WAIT)
    t_end = time.monotonic()
    assert code == 1                                   # deaf had to be killed: a failure
    ev = notes(tmp_path)
    assert [(n, w) for n, w, _ in ev] == [("deaf", "SIGINT"), ("deaf", "SIGTERM"),
                                          ("termable", "SIGINT"), ("termable", "SIGTERM"),
                                          ("plain", "SIGINT")]
    t = {(n, w): s for n, w, s in ev}
    slack = 1.5   # scheduling delay on a loaded machine
    assert t_int * 0.95 <= t[("deaf", "SIGTERM")] - t[("deaf", "SIGINT")] <= t_int + slack
    # the child notes SIGTERM when it gets to run, which on a loaded machine is a while after the
    # launcher sent it (seen: 0.19 s), so the SIGTERM -> SIGKILL wait looks that much shorter
    assert t_term - 0.5 <= t_dead - t[("deaf", "SIGTERM")] <= t_term + slack
    assert t_int * 0.95 <= t[("termable", "SIGTERM")] - t[("termable", "SIGINT")] <= t_int + slack
    assert t_end - t0 <= 2 * t_int + t_term + 4 * slack
    final = run.run_yaml()
    deaf = final["nodes"]["deaf"]["exits"][-1]
    assert deaf["stopped_by"] == "SIGKILL" and deaf["signal"] == "SIGKILL" and deaf["failed"]
    termable = final["nodes"]["termable"]["exits"][-1]
    assert termable["stopped_by"] == "SIGTERM" and termable["exit_code"] == 0 and not termable["failed"]
    plain = final["nodes"]["plain"]["exits"][-1]
    assert plain["stopped_by"] == "SIGINT" and not plain["failed"]
    assert final["failed"] == ["deaf"]
    assert run.leftovers() == []


def test_processes_left_in_a_nodes_group_are_killed(tmp_path, env, runs):
    prof = write_profile(tmp_path, [{"name": "spawner", "module": "spawner_child"}])
    run = launch(runs, tmp_path, prof, env)
    run.wait_started(WAIT)
    line = run.wait_line("[spawner] grandchild ", WAIT)
    grandchild = int(line.split()[-1])
    assert process_alive(grandchild)
    assert run.stop(WAIT) == 0
    assert not process_alive(grandchild)
    assert any("killing 1 process(es) left in its group" in ln for ln in run.lines)
    assert run.leftovers() == []


def test_launcher_killed_takes_its_nodes_along(tmp_path, env, runs):
    prof = write_profile(tmp_path, [{"name": n, "module": "ok_child"} for n in ("a", "b")])
    run = launch(runs, tmp_path, prof, env)
    summary = run.wait_started(WAIT)
    pids = [summary["nodes"][n]["pid"] for n in ("a", "b")]
    run.proc.kill()                     # SIGKILL: the launcher cannot clean up itself
    run.wait_exit(WAIT)
    for pid in pids:                     # PR_SET_PDEATHSIG delivers SIGTERM to each node
        assert wait_gone(pid, WAIT), f"node pid {pid} outlived its launcher"


def test_required_node_ending_stops_everything(tmp_path, env, runs):
    prof = write_profile(tmp_path, [
        {"name": "a", "module": "ok_child"},
        {"name": "clock", "module": "late_fail_child", "required": True}])
    os.mkfifo(tmp_path / "a_up")
    run = launch(runs, tmp_path, prof, {**env, "UP_FIFO": str(tmp_path / "a_up")})
    code = run.wait_exit(WAIT)
    assert code == 1
    final = run.run_yaml()
    assert final["stop_reason"].startswith("required node clock ended (exit code 3)")
    assert final["nodes"]["a"]["exits"][-1]["stopped_by"] == "SIGINT"
    assert final["failed"] == ["clock"]


def test_duration_stops_the_run(tmp_path, env, runs):
    prof = write_profile(tmp_path, [{"name": "a", "module": "ok_child"}])
    run = launch(runs, tmp_path, prof, env, "--duration", "0.5")
    run.wait_started(WAIT)
    assert run.wait_exit(WAIT) == 0
    final = run.run_yaml()
    assert final["stop_reason"] == "duration of 0.5 s reached"
    assert final["nodes"]["a"]["exits"][-1]["stopped_by"] == "SIGINT"


def test_bad_profile_exits_2_with_the_key(tmp_path, env, runs):
    prof = tmp_path / "bad.yaml"
    prof.write_text("format: mobi_profile/1\nnodes:\n  - {name: a, module: ok_child, restart: always}\n")
    run = launch(runs, tmp_path, prof, env)
    assert run.wait_exit(WAIT) == 2
    text = "\n".join(run.lines)
    assert f"{prof}: nodes[0] (a).restart: must be one of never, on-failure, got 'always'" in text
    assert "Traceback" not in text
    assert not (tmp_path / "run" / "run.yaml").exists()


def test_second_signal_skips_the_current_wait(tmp_path, env, runs):
    prof = write_profile(tmp_path, [{"name": "deaf", "module": "stubborn_child", "parameters": {"term_ok": True}}],
                         stop={"sigint_timeout": 60.0, "sigterm_timeout": 60.0, "sigkill_timeout": 2.0})
    run = launch(runs, tmp_path, prof, env)
    run.wait_started(WAIT)
    run.wait_line("[deaf] ready deaf", WAIT)
    run.proc.send_signal(signal.SIGINT)
    run.wait_line("[deaf] got SIGINT, ignoring it", WAIT)
    run.proc.send_signal(signal.SIGINT)          # impatient user: Ctrl-C again
    assert run.wait_exit(WAIT) == 0              # it exited cleanly on the early SIGTERM
    t = {w: s for _, w, s in notes(tmp_path)}
    assert t["SIGTERM"] - t["SIGINT"] < 10.0     # far less than the 60 s sigint_timeout
    assert any("received SIGINT again: escalating now" in ln for ln in run.lines)
    assert run.run_yaml()["nodes"]["deaf"]["exits"][-1]["stopped_by"] == "SIGTERM"
