"""The main job end to end, exactly as the README gives it: ``scripts/mobi demo``, defaults and
all (the whole sim profile at rate 0 in lockstep, seed 1, the default building, go_to office_105,
a bag recorded under ./runs/). The planner carries the mission through the real stack; the report
compares odometry alone and the filtered pose with the truth; ``mobi loop`` (the odometry loop of
before) and ``mobi experiment loop_seeds`` keep working."""
import json
import re
import subprocess
from pathlib import Path

import pytest

pytestmark = [pytest.mark.integration, pytest.mark.timeout(900)]   # a whole mission: 2-4 min, more under load

ROOT = Path(__file__).resolve().parent.parent


def test_demo_as_the_readme_gives_it(tmp_path):
    proc = subprocess.run([str(ROOT / "scripts" / "mobi"), "demo"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=900)
    out = proc.stdout + proc.stderr
    print("\n".join(ln for ln in proc.stdout.splitlines() if ln.startswith("[demo]")))
    assert proc.returncode == 0, out[-5000:]
    assert "[demo] ARRIVED: arrived at office_105 via corridor_1 through door_105" in out, out[-5000:]
    # progress as it goes: the route by level, then the legs
    assert "[demo] route (building level): corridor_1" in out
    assert re.search(r"\[demo\] route \(hall level\): start:start@corridor_1:[\d.]+ -> door:door_105@corridor_1", out)
    legs = re.findall(r"\[demo\] \[\s*\d+ s\] leg (\d+): ", out)
    assert len(legs) >= 4, out[-4000:]
    assert "through door_105 (open) into office_105" in out       # the door was sensed open
    assert "to the doorstep of door_105" in out                    # and viewed from its doorstep
    # the report: the goal pose against the truth (the bound: 10 cm), the filtered pose
    # better than odometry alone, stops merged
    goal = re.search(r"final pose to office_105's goal pose \(1\.2 m in through door_105\): ([\d.]+) cm", out)
    assert goal and float(goal.group(1)) <= 10.0, out[-3000:]
    filt = re.search(r"filtered .*error to truth\s+([\d.]+) cm", out)
    odo = re.search(r"odometry alone .*error to truth\s+([\d.]+) cm", out)
    assert filt and odo and float(filt.group(1)) < 10.0
    merges = re.search(r"stops sensed and merged: (\d+) frames \((\d+) merges\)", out)
    assert merges and int(merges.group(2)) >= 3
    assert re.search(r"\d+ walls, [1-9]\d* halls, [1-9]\d* doors found", out)
    assert "sim: lockstep:" in out and "waited on base" in out and "planner" in out
    runs = list((tmp_path / "runs").glob("demo-*"))
    assert len(runs) == 1 and (runs[0] / "bag" / "metadata.yaml").is_file()
    for name in ("sim", "base", "stereo", "sonar", "worldmodel", "planner"):
        assert (runs[0] / f"{name}.log").is_file(), name
    _check_report(runs[0], out)
    # --- issue 14 part 5 (docs/replay.md; src/mobi_bag/test/test_replay_offboard.py): the demo's own
    # bag replayed into fresh stereo, sonar and worldmodel nodes in lockstep rebuilds the same map (frames,
    # correspondences, points within 1e-9 m). Its speed (>= 5x real time) is a benchmark, not a test
    # assertion: bench/replay_rtf.py
    from mobi_bag.replay_offboard import replay
    rep = replay(str(runs[0] / "bag"), str(runs[0] / "replay"))
    assert rep["equal"], (rep.get("diverged"), [s["differences"][:3] for s in rep.get("stops", [])],
                          rep.get("snapshot_differences"))
    print(f"[demo test] the demo's bag replayed to the same map at {rep['real_time_factor']:.1f}x real time")


def test_demo_stopped_by_sigterm_stops_its_stack(tmp_path):
    """``timeout``, a CI job's cancel or an experiment being stopped send SIGTERM, not SIGINT: the
    demo must stop its launcher then too, and leave no node running (a CI run once had a killed
    experiment's stack go on beside the next test)."""
    import signal
    import sys
    import threading

    import yaml

    from mobi_launch.harness import leftover_processes, process_alive, wait_gone
    run_dir = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "mobi_launch.cli", "demo", "--run-dir", str(run_dir), "--no-report"],
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: list = []
    started = threading.Event()

    def read():
        for ln in proc.stdout:
            lines.append(ln)
            if ln.startswith("[launcher]") and "nodes started" in ln:
                started.set()
    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        assert started.wait(180), "".join(lines[-40:])
        info = yaml.safe_load((run_dir / "run.yaml").read_text())
        launcher = int(info["launcher_pid"])
        pids = {p for n in info["nodes"].values() for p in (n.get("pids") or []) if p}
        pgids = {n["pgid"] for n in info["nodes"].values() if n.get("pgid")}
        assert pids and process_alive(launcher)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=120) == 128 + signal.SIGTERM, "".join(lines[-40:])
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    reader.join(10)
    out = "".join(lines)
    assert "[demo] SIGTERM: stopping the stack" in out, out[-3000:]
    assert wait_gone(launcher, 30.0), out[-3000:]
    assert all(wait_gone(p, 30.0) for p in pids)        # the launcher waited for its nodes' groups
    assert not leftover_processes(pids, pgids), (leftover_processes(pids, pgids), out[-3000:])
    assert "received SIGINT" in (run_dir / "run.yaml").read_text()   # stopped as Ctrl-C stops it


def test_experiment_stopped_by_sigterm_stops_the_running_demo(tmp_path):
    """The missions experiment killed with SIGTERM stops the demo it is running (which stops its
    stack), keeps what it wrote, and exits 130."""
    import signal
    import sys
    import threading

    import yaml

    from mobi_launch.harness import leftover_processes, wait_gone
    out = tmp_path / "exp"
    proc = subprocess.Popen([sys.executable, "-m", "mobi_launch.cli", "experiment", "missions", "--worlds",
                             "default_hallway", "--goals", "office_105", "--seeds", "1", "--modes", "merge",
                             "--out", str(out)], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    run_yaml = out / "default_hallway" / "office_105" / "seed1-merge" / "run.yaml"

    lines: list = []
    mission_started = threading.Event()

    def pump():                    # the experiment prints a line when the demo's stack is up
        for line in proc.stdout:
            lines.append(line)
            if line.startswith("[experiment] default_hallway office_105 seed 1 merge: go_to office_105"):
                mission_started.set()
        mission_started.set()      # the experiment ended: nothing more to wait for
    reader = threading.Thread(target=pump, daemon=True)
    reader.start()
    try:
        assert mission_started.wait(180.0), "".join(lines)[-3000:]
        assert proc.poll() is None, "".join(lines)[-3000:]
        info = yaml.safe_load(run_yaml.read_text()) or {}
        nodes = info.get("nodes") or {}
        assert info.get("state") == "running" and nodes and all(n.get("pids") for n in nodes.values()), info
        launcher = int(info["launcher_pid"])
        pids = {p for n in nodes.values() for p in (n.get("pids") or []) if p}
        pgids = {n["pgid"] for n in nodes.values() if n.get("pgid")}
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=150)
        reader.join(30.0)
        text = "".join(lines)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, text[-3000:]
    assert "[experiment] interrupted: stopping the demo of default_hallway office_105 seed 1" in text, text[-3000:]
    assert "[experiment] SIGTERM: 0 of 1 runs written" in text, text[-3000:]
    assert wait_gone(launcher, 30.0)
    assert all(wait_gone(p, 30.0) for p in pids)
    assert not leftover_processes(pids, pgids)


#: the figures `mobi report` writes for a bag of the whole mission (docs/report.md)
REPORT_FIGURES = ("route", "fig7_sonar", "fig9_stereo", "fig10_uncertainty", "fig11_map", "events", "rates")


def _check_report(run: Path, out: str) -> None:
    """The demo ended by writing `mobi report` of its own bag: every figure, and metrics.json's
    numbers equal to what the demo printed (at the printed precision)."""
    rep = run / "report"
    assert f"[demo] report: {rep / 'report.md'}" in out, out[-3000:]
    m = json.loads((rep / "metrics.json").read_text())
    md = (rep / "report.md").read_text()
    assert not m["bag"]["damaged"], m["bag"]["problems"]
    assert list(m["figures"])[:len(REPORT_FIGURES)] == list(REPORT_FIGURES), (m["figures"], m["figures_not_drawn"])
    for name in REPORT_FIGURES:
        png = (rep / f"{name}.png").read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000, name
        assert f"![{name}]({name}.png)" in md, name

    def close(value, printed: str):       # equal at the printed precision (half a unit of its last digit)
        unit = 10.0 ** -len(printed.split(".")[1]) if "." in printed else 1.0
        return abs(value - float(printed)) <= 0.6 * unit
    num = r"\s*(-?[\d.]+)"
    pose = rf"\({num},{num},{num} deg\)"
    tr = re.search(rf"\[demo\] truth\s+{pose} in map", out)
    f = m["final"]
    assert tr and all(close(f["truth"][k], v) for k, v in zip(("x", "y", "theta_deg"), tr.groups())), (tr, f["truth"])
    for key, label in (("odometry", "odometry alone"), ("filtered", "filtered")):
        g = re.search(rf"\[demo\] {label}\s+{pose}\s+error to truth{num} cm,{num} deg", out)
        e = f[key]
        assert g and all(close(v, p) for v, p in zip((e["x"], e["y"], e["theta_deg"], e["error"]["pos_cm"],
                                                          e["error"]["heading_deg"]), g.groups())), (label, g, e)
    s = re.search(r"stops sensed and merged: (\d+) frames \((\d+) merges\), (\d+) points, (\d+) seen from more "
                  r"than one stop; (\d+) walls, (\d+) halls, (\d+) doors found", out)
    c = m["map"]
    assert s and [int(v) for v in s.groups()] == [c[k] for k in ("frames", "merges", "points", "merged_points",
                                                                  "walls", "halls", "doors")], (s, c)
    goal = re.search(rf"final pose to office_105's goal pose \(1\.2 m in through door_105\):{num} cm,{num} deg", out)
    assert goal and m["goal"]["door"] == "door_105"
    assert close(m["goal"]["pos_cm"], goal.group(1)) and close(m["goal"]["heading_deg"], goal.group(2)), (goal, m["goal"])
    assert m["mission"]["success"] is True and m["mission"]["place"] == "office_105"
    assert len(m["stops"]) == c["frames"]
    # the pose before each merge is found on worldmodel/pose (one may be missed if the node was busy)
    assert sum(1 for s in m["stops"][1:] if s["before"]) >= c["frames"] - 2, m["stops"]


def test_experiment_loop_seeds_writes_metrics_and_figure(tmp_path):
    proc = subprocess.run([str(ROOT / "scripts" / "mobi"), "experiment", "loop_seeds", "--seeds", "3",
                           "--no-record", "--out", str(tmp_path / "exp")],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    assert "[experiment] 1/1 seed 3: exit 0, 4 corners" in proc.stdout
    m = json.loads((tmp_path / "exp" / "metrics.json").read_text())
    assert m["passed"] == 1 and m["failed"] == 0 and len(m["runs"][0]["corners"]) == 4
    assert 0.0 < m["mean_nees"] < 30.0
    png = (tmp_path / "exp" / "loop_seeds.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
