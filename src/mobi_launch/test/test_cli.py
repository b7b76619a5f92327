"""Argument handling of ``mobi``: launch options into node commands and environment, clear
errors, and the dispatch of ``demo`` and ``bag`` to their packages."""
from __future__ import annotations

import math
import os
import subprocess
import sys
import types
from pathlib import Path

import pytest

from mobi_launch import cli
from mobi_launch.profile import node_command

PROFILE = """\
format: mobi_profile/1
nodes:
  - {name: sim, module: json.tool, use_sim_time: false}
  - {name: base, module: json, parameters: {max_speed: 0.3}}
  - {name: stereo, module: json, host: offboard}
"""


@pytest.fixture
def profile(tmp_path) -> Path:
    p = tmp_path / "prof.yaml"
    p.write_text(PROFILE)
    return p


def plan(*argv, environ=None):
    args = cli.launch_parser().parse_args(list(argv))
    return cli.plan_launch(args, environ=environ if environ is not None else {"PATH": "/bin"})


def params_of(rn) -> dict:
    cmd = node_command("py", rn)
    return dict(cmd[i + 1].split(":=", 1) for i, a in enumerate(cmd) if a == "-p")


def test_world_rate_set_reach_the_right_nodes(profile, tmp_path):
    world = tmp_path / "w.yaml"
    world.write_text("format: mobi_world/1\n")
    p = plan(str(profile), "--world", str(world), "--rate", "0", "--set", "base.max_speed=0.5",
             "--set", "base.frames=[odom, base_link]", "--set", "sim.seed=7", "--set", "sim.rate=2",
             "--run-dir", str(tmp_path / "r"))
    by = {rn.spec.name: rn for rn in p.nodes}
    assert params_of(by["sim"]) == {"world": str(world.resolve()), "rate": "2", "seed": "7",
                                    "use_sim_time": "false"}     # --set after --rate wins
    assert params_of(by["base"]) == {"max_speed": "0.5", "frames": "[odom, base_link]",
                                     "use_sim_time": "true"}
    assert params_of(by["stereo"]) == {"use_sim_time": "true"}
    assert p.run_dir == (tmp_path / "r").resolve()
    assert p.duration is None


LOCKSTEP_PROFILE = PROFILE.replace("nodes:", "lockstep: {participants: [base], timeout: 1.5}\nnodes:")


def test_lockstep_profile_sets_the_sim_and_its_participants(tmp_path):
    path = tmp_path / "ls.yaml"
    path.write_text(LOCKSTEP_PROFILE)
    by = {rn.spec.name: params_of(rn) for rn in plan(str(path), "--lockstep-with", "demo").nodes}
    assert by["sim"]["lockstep.participants"] == "[base, demo]"
    assert by["sim"]["lockstep.timeout"] == "1.5" and by["sim"]["lockstep.on_timeout"] == "continue"
    assert by["base"]["lockstep"] == "true"
    assert "lockstep" not in by["stereo"]
    # --set wins over the profile's lockstep
    by = {rn.spec.name: params_of(rn) for rn in plan(str(path), "--set", "sim.lockstep.timeout=0.3").nodes}
    assert by["sim"]["lockstep.timeout"] == "0.3"
    # real time, free running: nothing set, the nodes' defaults (no lockstep) apply
    by = {rn.spec.name: params_of(rn) for rn in plan(str(path), "--no-lockstep").nodes}
    assert not any(k.startswith("lockstep") for k in by["sim"]) and "lockstep" not in by["base"]
    with pytest.raises(cli.UsageError, match="--lockstep-with: --no-lockstep was given"):
        plan(str(path), "--no-lockstep", "--lockstep-with", "demo")


def test_lockstep_with_needs_a_lockstep_profile(profile):
    with pytest.raises(cli.UsageError, match="has no lockstep"):
        plan(str(profile), "--lockstep-with", "demo")


def test_rate_is_a_float_parameter(profile):
    p = plan(str(profile), "--rate", "3")
    assert params_of(p.nodes[0])["rate"] == "3.0"


def test_domain_gives_an_isolated_environment(profile):
    p = plan(str(profile), "--domain", "42", environ={"PATH": "/bin", "ROS_STATIC_PEERS": "10.0.0.1"})
    env = p.env
    assert env["ROS_DOMAIN_ID"] == "42"
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert "ROS_STATIC_PEERS" not in env
    assert Path(env["FASTRTPS_DEFAULT_PROFILES_FILE"]).name == "fastdds_fast_discovery.xml"
    assert Path(env["FASTRTPS_DEFAULT_PROFILES_FILE"]).is_file()
    assert env["PATH"] == "/bin"
    p = plan(str(profile), environ={"PATH": "/bin", "ROS_DOMAIN_ID": "9"})
    run_id = p.env.pop("MOBI_RUN_ID")                          # one per launch (crash-recovery state)
    assert len(run_id) == 32 and run_id != plan(str(profile)).env["MOBI_RUN_ID"]
    assert p.env == {"PATH": "/bin", "ROS_DOMAIN_ID": "9"}    # without --domain: inherited as is


def test_host_selects_one_side(profile):
    assert [rn.spec.name for rn in plan(str(profile), "--host", "robot").nodes] == ["sim", "base"]
    assert [rn.spec.name for rn in plan(str(profile), "--host", "offboard").nodes] == ["stereo"]


def test_default_run_dir_is_timestamped_and_unique(tmp_path):
    a = cli.default_run_dir(tmp_path)
    a.mkdir()
    b = cli.default_run_dir(tmp_path)
    assert a.parent == tmp_path and b.parent == tmp_path and a != b
    assert len(a.name) == len("20261214T204900Z") and a.name.endswith("Z")


@pytest.mark.parametrize("argv,message", [
    (["--world", "/nonexistent/w.yaml"], "--world /nonexistent/w.yaml: no such file"),
    (["--set", "planner.x=1"], "has no node 'planner'"),
    (["--set", "base"], "--set base: expected node.param=value"),
])
def test_usage_errors(profile, argv, message):
    with pytest.raises((cli.UsageError, cli.ProfileError), match=None) as exc:
        plan(str(profile), *argv)
    assert message in str(exc.value)


def test_world_needs_a_sim_node(tmp_path):
    p = tmp_path / "nosim.yaml"
    p.write_text("format: mobi_profile/1\nnodes: [{name: base, module: json}]\n")
    with pytest.raises(cli.UsageError, match=r"--world/--rate: profile .*nosim.yaml has no simulator node"):
        plan(str(p), "--rate", "1")


@pytest.mark.parametrize("argv,message", [
    (["--domain", "x"], "argument --domain: not an integer: 'x'"),
    (["--domain", "150"], "150: a ROS domain id on one host is 0..101 or 215..232"),
    (["--rate", "-1"], "argument --rate: must be a finite number >= 0, got -1"),
    (["--rate", "fast"], "argument --rate: not a number: 'fast'"),
    (["--duration", "0"], "argument --duration: must be > 0, got 0"),
    (["--host", "moon"], "argument --host: invalid choice: 'moon'"),
])
def test_bad_option_values(profile, capsys, argv, message):
    with pytest.raises(SystemExit) as exc:
        cli.launch_parser().parse_args([str(profile), *argv])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_record_adds_the_recorder_first(profile, tmp_path, monkeypatch):
    real = cli.module_exists
    monkeypatch.setattr(cli, "module_exists", lambda name: name == cli.RECORDER_MODULE or real(name))
    p = plan(str(profile), "--record", "--run-dir", str(tmp_path / "r"))
    rec = p.nodes[0]
    assert [rn.spec.name for rn in p.nodes] == ["recorder", "sim", "base", "stereo"]
    assert rec.spec.module == cli.RECORDER_MODULE and not rec.spec.ros_args
    assert node_command("py", rec) == ["py", "-m", "mobi_bag.record", "-o", str((tmp_path / "r" / "bag").resolve()),
                                       "--node-name", cli.RECORDER_NODE, "--use-sim-time"]


def test_record_without_the_recorder_fails_clearly(profile, monkeypatch):
    monkeypatch.setattr(cli, "module_exists", lambda name: False)
    with pytest.raises(cli.UsageError, match=r"--record: the bag recorder \(mobi_bag\.record\) is not installed yet"):
        plan(str(profile), "--record")


def test_cmd_launch_errors_exit_2_without_traceback(profile, capsys):
    assert cli.main(["launch", str(profile), "--set", "nobody.x=1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mobi launch: error: --set nobody.x=1: profile ") and "Traceback" not in err
    assert cli.main(["launch", "no_such_profile"]) == 2
    assert "no profile named 'no_such_profile'" in capsys.readouterr().err


def test_dry_run_prints_the_commands(profile, capsys):
    assert cli.main(["launch", str(profile), "--dry-run", "--set", "base.max_speed=1"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert [ln.split()[0] for ln in out] == ["[sim]", "[base]", "[stereo]"]
    assert out[1].endswith("-m json --ros-args -r __node:=base -p max_speed:=1 -p use_sim_time:=true")


def test_help_everywhere(capsys):
    assert cli.main(["--help"]) == 0
    out = capsys.readouterr().out
    for word in ("launch", "demo", "bag"):
        assert word in out
    assert cli.main([]) == 2
    with pytest.raises(SystemExit) as exc:
        cli.main(["launch", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for opt in ("--world", "--rate", "--domain", "--set", "--run-dir", "--record", "--duration"):
        assert opt in out
    assert cli.main(["fly"]) == 2
    assert "unknown command 'fly'" in capsys.readouterr().err


def test_dispatch_passes_argv_and_exit_code(monkeypatch):
    seen = []
    fake = types.SimpleNamespace(main=lambda argv: seen.append(argv) or 5)
    monkeypatch.setattr(cli, "module_exists", lambda name: True)
    assert cli.dispatch("bag", ["info", "x", "--help"], importer=lambda name: fake) == 5
    assert cli.dispatch("demo", [], importer=lambda name: types.SimpleNamespace(main=lambda a: None)) == 0
    assert seen == [["info", "x", "--help"]]
    assert cli.dispatch("demo", [], importer=lambda name: types.SimpleNamespace()) == 2


def test_dispatch_of_a_missing_package(monkeypatch, capsys):
    monkeypatch.setattr(cli, "module_exists", lambda name: False)
    assert cli.main(["bag", "info", "x"]) == 2
    assert "mobi bag: not available: mobi_bag.cli is not installed yet" in capsys.readouterr().err
    assert cli.main(["demo"]) == 2
    assert "mobi demo: not available: mobi_launch.demo is not installed yet" in capsys.readouterr().err


def test_wrapper_script_runs_the_cli():
    top = Path(__file__).resolve().parents[3]
    env = dict(os.environ)
    out = subprocess.run([sys.executable, "-m", "mobi_launch.cli", "--help"], capture_output=True,
                         text=True, timeout=60, env=env, cwd=top)
    assert out.returncode == 0 and "launch" in out.stdout
    assert "mobi_launch.cli" in (top / "scripts" / "mobi").read_text()


PLAN_PROFILE = """\
format: mobi_profile/1
sim_node: sim
nodes:
  - {name: sim, module: json.tool, use_sim_time: false}
  - {name: worldmodel, module: mobi_worldmodel.worldmodel_node}
  - {name: planner, module: mobi_planner.planner_node}
"""


def test_any_world_gets_a_plan_drafted_into_the_run_dir(tmp_path):
    """`launch sim --world FILE` without --plan: a blurred, seeded plan of that world in the run
    directory, given to both readers; --plan gives a file; neither: the shipped default plan."""
    from mobi_planner.plan import default_plan_path, load_plan
    from mobi_sim.world import default_world_path

    prof = tmp_path / "p.yaml"
    prof.write_text(PLAN_PROFILE)
    world = default_world_path().parent / "two_doors.yaml"
    p = plan(str(prof), "--world", str(world), "--run-dir", str(tmp_path / "r"))
    by = {rn.spec.name: rn for rn in p.nodes}
    drafted = tmp_path / "r" / "plan.yaml"
    assert params_of(by["planner"])["plan"] == str(drafted) == params_of(by["worldmodel"])["plan"]
    pl = load_plan(drafted)
    assert set(pl.rooms) == {"lab", "office_s"} and len(pl.rooms["lab"].doors) == 2
    assert "drafted by 'mobi launch'" in drafted.read_text().splitlines()[0]
    # another seed blurs differently; the same seed the same
    p2 = plan(str(prof), "--world", str(world), "--run-dir", str(tmp_path / "r2"), "--plan-seed", "2")
    assert (tmp_path / "r2" / "plan.yaml").read_text() != drafted.read_text()
    plan(str(prof), "--world", str(world), "--run-dir", str(tmp_path / "r3"))
    assert (tmp_path / "r3" / "plan.yaml").read_text() == drafted.read_text()
    del p2
    # --plan: that file (and it must exist)
    p = plan(str(prof), "--plan", str(drafted), "--run-dir", str(tmp_path / "r4"))
    assert params_of({rn.spec.name: rn for rn in p.nodes}["planner"])["plan"] == str(drafted.resolve())
    with pytest.raises(cli.UsageError, match="--plan .*no such file"):
        plan(str(prof), "--plan", str(tmp_path / "nope.yaml"), "--run-dir", str(tmp_path / "r5"))
    # neither: the shipped plan of the default building
    p = plan(str(prof), "--run-dir", str(tmp_path / "r6"))
    assert params_of({rn.spec.name: rn for rn in p.nodes}["worldmodel"])["plan"] == str(default_plan_path())
    # a world that cannot be drafted: the error names it
    bad = tmp_path / "bad.yaml"
    bad.write_text("format: mobi_world/1\nwalls: 3\n")
    with pytest.raises(cli.UsageError, match="cannot draft a plan"):
        plan(str(prof), "--world", str(bad), "--run-dir", str(tmp_path / "r7"))


def test_sim_profile_hands_one_fresh_key_to_the_base_and_its_commanders(tmp_path):
    from mobi_common import authority
    run = tmp_path / "run"
    by = {rn.spec.name: params_of(rn) for rn in plan("sim", "--run-dir", str(run)).nodes}
    key = str(run / "command.key")
    assert by["base"]["authority.enabled"] == "true" and by["base"]["authority.key_file"] == key
    assert by["planner"]["authority.key_file"] == key and by["sonar"]["authority.key_file"] == key
    assert "authority.key_file" not in by["worldmodel"] and "authority.key_file" not in by["sim"]
    assert len(authority.load_key(key)) == 32
    # off by the switch: nobody gets a key
    by = {rn.spec.name: params_of(rn) for rn in plan("sim", "--run-dir", str(tmp_path / "r2"), "--no-authority").nodes}
    assert not any(k.startswith("authority.") for p in by.values() for k in p)
    # a shared key for two hosts' launchers; a bad one is refused naming the file
    shared = authority.write_key(tmp_path / "shared.key")
    by = {rn.spec.name: params_of(rn) for rn in plan("sim", "--run-dir", str(tmp_path / "r3"),
                                                     "--authority-key", str(shared)).nodes}
    assert by["base"]["authority.key_file"] == str(shared.resolve())
    (tmp_path / "bad.key").write_text("zz\n")
    with pytest.raises(cli.UsageError, match="bad.key: the command key is not hex"):
        plan("sim", "--run-dir", str(tmp_path / "r4"), "--authority-key", str(tmp_path / "bad.key"))
    with pytest.raises(cli.UsageError, match="has no command authority"):
        plan("robot", "--run-dir", str(tmp_path / "r5"), "--authority-key", str(shared))


def test_run_dir_is_substituted_in_parameters(tmp_path):
    run = tmp_path / "run"
    by = {rn.spec.name: params_of(rn) for rn in plan("sim", "--run-dir", str(run)).nodes}
    assert by["worldmodel"]["snapshot"] == str(run.resolve() / "worldmodel.snapshot.json")


def test_a_two_host_profile_needs_the_shared_key(tmp_path):
    from mobi_common import authority
    onboard = tmp_path / "onboard.yaml"
    onboard.write_text("format: mobi_profile/1\nauthority: {base: base, commanders: [planner]}\nnodes:\n"
                       "  - {name: base, module: json}\n")
    offboard = tmp_path / "offboard.yaml"
    offboard.write_text("format: mobi_profile/1\nauthority: {base: base, commanders: [planner]}\nnodes:\n"
                        "  - {name: planner, module: json}\n  - {name: stereo, module: json}\n")
    with pytest.raises(cli.UsageError, match="give both the same --authority-key"):
        plan(str(onboard), "--run-dir", str(tmp_path / "a"))
    key = authority.write_key(tmp_path / "link.key")
    on = {rn.spec.name: params_of(rn) for rn in plan(str(onboard), "--run-dir", str(tmp_path / "a"),
                                                    "--authority-key", str(key)).nodes}
    off = {rn.spec.name: params_of(rn) for rn in plan(str(offboard), "--run-dir", str(tmp_path / "b"),
                                                     "--authority-key", str(key)).nodes}
    assert on["base"]["authority.enabled"] == "true" and on["base"]["authority.key_file"] == str(key.resolve())
    assert off["planner"]["authority.key_file"] == str(key.resolve()) and "authority.key_file" not in off["stereo"]
    assert not any(k.startswith("authority") for k in params_of(plan(str(onboard), "--run-dir", str(tmp_path / "c"),
                                                                      "--no-authority").nodes[0]))


def test_demo_goal_is_a_place_or_a_pose(capsys):
    """`mobi demo --goal`: a place name, or X,Y[,THETA_DEG] in map (planner/go_to use_pose); a pose
    that is not finite is a usage error (exit 2), not a mission."""
    from mobi_launch import demo
    assert demo.goal_pose("office_105") is None and demo.goal_pose("a,b") is None
    assert demo.goal_pose("6.5,0.1") == (6.5, 0.1, 0.0)
    x, y, th = demo.goal_pose("6.5,-0.1,90")
    assert (x, y) == (6.5, -0.1) and abs(th - math.pi / 2) < 1e-12
    with pytest.raises(SystemExit) as e:
        demo.main(["--goal", "nan,1"])
    assert e.value.code == 2 and "not finite" in capsys.readouterr().err
