"""Profile parsing and validation: the shipped profiles, every schema error naming file and key,
parameter values that survive the trip through ``-p name:=value``, and the node command line."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from mobi_launch.profile import (NodeSpec, ProfileError, ResolvedNode, find_profile, format_param_value,
                                 load_profile, node_command, package_dirs, parse_set, resolve_path,
                                 resolve_profile)

GOOD = """\
format: mobi_profile/1
description: test
nodes:
  - name: sim
    module: json.tool
    use_sim_time: false
    required: true
  - name: base
    module: json
    params: [pkg://mobi_common/config/robot.yaml, local.yaml]
    remap: {cmd_vel: teleop/cmd_vel}
    parameters: {max_speed: 0.5, frames: [odom, base_link]}
    restart: on-failure
    max_restarts: 2
"""


def write(tmp_path: Path, text: str, name: str = "p.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_good_profile_parses_with_defaults(tmp_path):
    prof = load_profile(write(tmp_path, GOOD))
    assert prof.names() == ["sim", "base"]
    assert prof.sim_node == "sim"
    sim, base = prof.nodes
    assert (sim.use_sim_time, sim.required, sim.restart, sim.host) == (False, True, "never", "robot")
    assert (base.use_sim_time, base.restart, base.max_restarts, base.restart_delay) == (True, "on-failure", 2, 0.5)
    assert base.remap == (("cmd_vel", "teleop/cmd_vel"),)
    assert dict(base.parameters) == {"max_speed": 0.5, "frames": ["odom", "base_link"]}
    assert prof.stop.sigint_timeout == 5.0 and prof.stop.sigterm_timeout == 3.0


@pytest.mark.parametrize("name", ["robot", "sim"])
def test_shipped_profiles(name):
    path = find_profile(name)
    prof = load_profile(path)
    assert prof.names()[:2] == ["sim", "base"]
    assert prof.node("sim").module == "mobi_sim.sim_node"
    assert prof.node("base").module == "mobi_base.base_node"
    # use_sim_time for every node but the clock source and the viewer (it samples on wall time)
    assert [n.use_sim_time for n in prof.nodes] == [n.name not in ("sim", "viewer") for n in prof.nodes]
    assert prof.node("sim").required and prof.node("sim").restart == "never"
    assert prof.node("base").restart == "on-failure"
    for n in prof.nodes:
        assert n.params and all(p.startswith("pkg://") for p in n.params)


@pytest.mark.parametrize("name", ["robot", "sim"])
def test_sim_family_profiles_run_in_lockstep_with_the_base(name):
    prof = load_profile(find_profile(name))
    assert prof.lockstep is not None and "base" in prof.lockstep.participants
    assert prof.lockstep.on_timeout == "continue" and prof.lockstep.timeout > 0


def test_robot_profile_is_robot_side_only():
    prof = load_profile(find_profile("robot"))
    assert {n.host for n in prof.nodes} == {"robot"}


BAD = [
    ("nodes: []\n", "format: must be 'mobi_profile/1', got None"),
    ("format: mobi_profile/1\nnodes: []\n", "nodes: must be a non-empty list of nodes"),
    ("format: mobi_profile/1\nnode: []\n", "node: unknown key"),
    ("format: mobi_profile/1\nnodes: [3]\n", "nodes[0]: must be a mapping"),
    ("format: mobi_profile/1\nnodes: [{module: json}]\n", "nodes[0].name: missing"),
    ("format: mobi_profile/1\nnodes: [{name: a}]\n", "nodes[0].module: missing"),
    ("format: mobi_profile/1\nnodes: [{name: a-b, module: json}]\n", "nodes[0].name: must be a ROS node name"),
    ("format: mobi_profile/1\nnodes: [{name: a, module: 'json/x'}]\n", "nodes[0] (a).module: must be a dotted"),
    ("format: mobi_profile/1\nnodes: [{name: a, module: json, host: moon}]\n",
     "nodes[0] (a).host: must be one of robot, offboard, got 'moon'"),
    ("format: mobi_profile/1\nnodes: [{name: a, module: json, restart: always}]\n",
     "nodes[0] (a).restart: must be one of never, on-failure, got 'always'"),
    ("format: mobi_profile/1\nnodes: [{name: a, module: json, max_restarts: -1}]\n",
     "nodes[0] (a).max_restarts: must be an integer in [0, 1000], got -1"),
    ("format: mobi_profile/1\nnodes: [{name: a, module: json, restart_delay: fast}]\n",
     "nodes[0] (a).restart_delay: must be a number of seconds"),
    ("format: mobi_profile/1\nnodes: [{name: a, module: json, use_sim_time: 'yes'}]\n",
     "nodes[0] (a).use_sim_time: must be true or false, got 'yes'"),
    ("format: mobi_profile/1\nnodes: [{name: a, module: json, params: [3]}]\n",
     "nodes[0] (a).params: must be a list of file paths"),
    ("format: mobi_profile/1\nnodes: [{name: a, module: json, remap: [x]}]\n",
     "nodes[0] (a).remap: must be a mapping from: to"),
    ("format: mobi_profile/1\nnodes: [{name: a, module: json, remap: {x: 'a b'}}]\n",
     "nodes[0] (a).remap.x: bad name to remap to: 'a b'"),
    ("format: mobi_profile/1\nnodes: [{name: a, module: json, parameters: {k: {x: 1}}}]\n",
     "nodes[0] (a).parameters.k: a parameter is a bool, int, float, string or list of them"),
    ("format: mobi_profile/1\nnodes: [{name: a, module: json, parameters: {k: [1, x]}}]\n",
     "nodes[0] (a).parameters.k: a list parameter holds values of one type"),
    ("format: mobi_profile/1\nnodes: [{name: a, module: json, colour: red}]\n",
     "nodes[0].colour: unknown key"),
    ("format: mobi_profile/1\nnodes: [{name: a, module: json}, {name: a, module: json}]\n",
     "nodes[1].name: duplicate node name 'a'"),
    ("format: mobi_profile/1\nsim_node: sim\nnodes: [{name: a, module: json}]\n",
     "sim_node: names no node of this profile: 'sim'"),
    ("format: mobi_profile/1\nstop: {sigint_timeout: 0}\nnodes: [{name: a, module: json}]\n",
     "stop.sigint_timeout: must be a number in (0, 600] seconds, got 0"),
    ("format: mobi_profile/1\nstop: {patience: 1}\nnodes: [{name: a, module: json}]\n",
     "stop.patience: unknown key"),
    ("format: mobi_profile/1\nnodes: [{name: a, module: json\n", "not valid YAML: line "),
    ("format: mobi_profile/1\nlockstep: {participants: [base]}\nnodes: [{name: a, module: json}]\n",
     "lockstep: needs a simulator node"),
    ("format: mobi_profile/1\nlockstep: [base]\nnodes: [{name: sim, module: json}]\n",
     "lockstep: must be a mapping"),
    ("format: mobi_profile/1\nlockstep: {participants: []}\nnodes: [{name: sim, module: json}]\n",
     "lockstep.participants: must be a non-empty list of node names"),
    ("format: mobi_profile/1\nlockstep: {participants: [a, a]}\nnodes: [{name: sim, module: json}]\n",
     "lockstep.participants: a name is listed twice"),
    ("format: mobi_profile/1\nlockstep: {participants: [a], timeout: 0}\nnodes: [{name: sim, module: json}]\n",
     "lockstep.timeout: must be a number of seconds in (0, 600], got 0"),
    ("format: mobi_profile/1\nlockstep: {participants: [a], on_timeout: wait}\nnodes: [{name: sim, module: json}]\n",
     "lockstep.on_timeout: must be continue or hold, got 'wait'"),
    ("format: mobi_profile/1\nlockstep: {participants: [a], every: 2}\nnodes: [{name: sim, module: json}]\n",
     "lockstep.every: unknown key"),
]


@pytest.mark.parametrize("text,message", BAD)
def test_bad_profiles_name_file_and_key(tmp_path, text, message):
    path = write(tmp_path, text)
    with pytest.raises(ProfileError) as exc:
        load_profile(path)
    assert str(exc.value).startswith(f"{path}: ")
    assert message in str(exc.value)


def test_unreadable_profile(tmp_path):
    with pytest.raises(ProfileError, match=r"no such profile file"):
        find_profile(str(tmp_path / "missing.yaml"))
    with pytest.raises(ProfileError, match=r"missing.yaml: cannot read"):
        load_profile(tmp_path / "missing.yaml")
    with pytest.raises(ProfileError, match=r"no profile named 'nope' \(known: .*robot.*sim"):
        find_profile("nope")


def test_resolve_params_pkg_and_relative(tmp_path):
    write(tmp_path, "base: {ros__parameters: {}}\n", "local.yaml")
    prof = load_profile(write(tmp_path, GOOD))
    resolved = resolve_profile(prof)
    files = resolved[1].param_files
    assert files[0].name == "robot.yaml" and files[0].parent.name == "config"
    assert files[0].parent.parent.name == "mobi_common" and files[0].is_file()
    assert files[1] == (tmp_path / "local.yaml").resolve()


def test_resolve_errors_name_the_key(tmp_path):
    prof = load_profile(write(tmp_path, GOOD))     # local.yaml missing
    with pytest.raises(ProfileError, match=r"p\.yaml: nodes\[1\] \(base\)\.params\[1\]: local\.yaml: no such file"):
        resolve_profile(prof)
    text = GOOD.replace("pkg://mobi_common/config/robot.yaml", "pkg://mobi_common/config/nothing.yaml")
    prof = load_profile(write(tmp_path, text))
    with pytest.raises(ProfileError, match=r"params\[0\]: pkg://mobi_common/config/nothing\.yaml: not found \(looked in"):
        resolve_profile(prof)
    text = GOOD.replace("pkg://mobi_common/", "pkg://no_such_pkg/")
    prof = load_profile(write(tmp_path, text))
    with pytest.raises(ProfileError, match=r"params\[0\]: pkg://no_such_pkg/config/robot\.yaml: package 'no_such_pkg' is not installed"):
        resolve_profile(prof)
    text = GOOD.replace("module: json.tool", "module: mobi_nothing.nowhere_node")
    prof = load_profile(write(tmp_path, text))
    with pytest.raises(ProfileError, match=r"nodes\[0\] \(sim\)\.module: no Python module 'mobi_nothing\.nowhere_node'"):
        resolve_profile(prof)
    write(tmp_path, "base: {ros__parameters: {}}\n", "local.yaml")
    assert [r.spec.name for r in resolve_profile(prof, check_modules=False)] == ["sim", "base"]


def test_pkg_dirs_prefer_the_source_tree_then_share():
    dirs = package_dirs("mobi_launch")
    assert dirs[0] == Path(__file__).resolve().parent.parent
    assert (dirs[0] / "package.xml").is_file()
    with pytest.raises(FileNotFoundError, match="must be pkg://<package>/<path>"):
        resolve_path("pkg://mobi_launch", Path("."))


VALUES = [True, False, 0, 3, -7, 0.5, 1.0, -2.5e-3, 1e20, "text", "1.0", "true", "", "a b", "/tmp/w.yaml",
          "null", [1, 2, 3], [0.5, 1.0], [True, False], ["odom", "base_link"], [1, 2.5]]


@pytest.mark.parametrize("value", VALUES)
def test_param_values_round_trip_with_their_type(value):
    text = format_param_value(value)
    back = yaml.safe_load(text)
    if isinstance(value, list) and any(isinstance(v, float) for v in value):
        value = [float(v) for v in value]   # a mixed int/float list is a double array
    assert back == value and type(back) is type(value)
    if isinstance(value, list):
        assert [type(v) for v in back] == [type(v) for v in value]
    assert "\n" not in text


def test_param_values_as_rcl_reads_them():
    """rcl parses `-p name:=text` as YAML: check a few through a real node's parameters."""
    code = r"""
import sys, rclpy
from rclpy.node import Node
rclpy.init(args=sys.argv)
n = Node("t", automatically_declare_parameters_from_overrides=True)
for k in ("a", "b", "c", "d", "e", "f"):
    v = n.get_parameter(k).value
    print(k, type(v).__name__, repr(list(v) if not isinstance(v, (bool, int, float, str)) else v))
n.destroy_node(); rclpy.shutdown()
"""
    values = {"a": 1, "b": 1.0, "c": "1.0", "d": True, "e": [0.5, 1.0], "f": "/tmp/w.yaml"}
    argv = [sys.executable, "-c", code, "--ros-args"]
    for k, v in values.items():
        argv += ["-p", f"{k}:={format_param_value(v)}"]
    out = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    got = dict(line.split(" ", 1) for line in out.stdout.strip().splitlines())
    assert got == {"a": "int 1", "b": "float 1.0", "c": "str '1.0'", "d": "bool True",
                   "e": "list [0.5, 1.0]", "f": "str '/tmp/w.yaml'"}


@pytest.mark.parametrize("value", [None, {"a": 1}, [], [[1]], [1, "a"], [True, 1]])
def test_bad_param_values(value):
    with pytest.raises(ValueError):
        format_param_value(value)


def test_parse_set_types_and_errors(tmp_path):
    prof = load_profile(write(tmp_path, GOOD))
    assert parse_set("base.max_speed=0.4", prof) == ("base", "max_speed", 0.4)
    assert parse_set("base.count=3", prof) == ("base", "count", 3)
    assert parse_set("base.on=true", prof) == ("base", "on", True)
    assert parse_set("base.frames=[a, b]", prof) == ("base", "frames", ["a", "b"])
    assert parse_set("base.name=hello world", prof) == ("base", "name", "hello world")
    assert parse_set("base.limits.max_speed=1", prof) == ("base", "limits.max_speed", 1)
    assert parse_set("base.eq=a=b", prof) == ("base", "eq", "a=b")
    with pytest.raises(ProfileError, match=r"--set planner\.x=1: profile .* has no node 'planner' \(nodes: sim, base\)"):
        parse_set("planner.x=1", prof)
    with pytest.raises(ProfileError, match=r"expected node\.param=value"):
        parse_set("base.x", prof)
    with pytest.raises(ProfileError, match=r"expected node\.param=value"):
        parse_set("x=1", prof)
    with pytest.raises(ProfileError, match=r"needs a value"):
        parse_set("base.x=null", prof)
    with pytest.raises(ProfileError, match=r"a parameter is a bool"):
        parse_set("base.x={a: 1}", prof)
    with pytest.raises(ProfileError, match=r"bad parameter name"):
        parse_set("base.1x=1", prof)


def test_node_command_line():
    spec = NodeSpec(name="base", module="mobi_base.base_node", remap=(("cmd_vel", "t/cmd_vel"),),
                    parameters=(("max_speed", 0.5), ("frames", ["odom", "base_link"])))
    rn = ResolvedNode(spec=spec, param_files=(Path("/a/base.yaml"), Path("/b/extra.yaml")))
    assert node_command("py", rn) == [
        "py", "-m", "mobi_base.base_node", "--ros-args", "-r", "__node:=base",
        "--params-file", "/a/base.yaml", "--params-file", "/b/extra.yaml",
        "-r", "cmd_vel:=t/cmd_vel", "-p", "max_speed:=0.5", "-p", "frames:=[odom, base_link]",
        "-p", "use_sim_time:=true"]
    sim = NodeSpec(name="sim", module="mobi_sim.sim_node", use_sim_time=False)
    assert node_command("py", ResolvedNode(sim, ()))[-2:] == ["-p", "use_sim_time:=false"]
    # an explicit use_sim_time parameter wins over the node default
    sim2 = sim.with_parameters({"use_sim_time": True, "rate": 2.0})
    assert node_command("py", ResolvedNode(sim2, ()))[-4:] == ["-p", "use_sim_time:=true", "-p", "rate:=2.0"]
    plain = NodeSpec(name="recorder", module="mobi_bag.record", args=("-o", "/x"), ros_args=False)
    assert node_command("py", ResolvedNode(plain, ())) == ["py", "-m", "mobi_bag.record", "-o", "/x"]


def test_profile_module_does_not_import_rclpy():
    code = "import sys, mobi_launch.profile, mobi_launch.launcher, mobi_launch.harness; " \
           "assert 'rclpy' not in sys.modules, 'rclpy imported'"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr


def test_integers_become_doubles_where_the_params_file_has_doubles(tmp_path):
    write(tmp_path, "base:\n  ros__parameters:\n    max_speed: 0.5\n    gains: [1.0, 2.0]\n"
                    "    limits: {accel: 0.2}\n    count: 3\n", "local.yaml")
    text = GOOD.replace("parameters: {max_speed: 0.5, frames: [odom, base_link]}",
                        "parameters: {max_speed: 1, gains: [3, 4], limits.accel: 2, count: 4, other: 5}")
    prof = load_profile(write(tmp_path, text))
    base = resolve_profile(prof)[1].spec
    got = dict(base.parameters)
    assert got == {"max_speed": 1.0, "gains": [3.0, 4.0], "limits.accel": 2.0, "count": 4, "other": 5}
    assert type(got["max_speed"]) is float and type(got["count"]) is int and type(got["other"]) is int
    assert node_command("py", resolve_profile(prof)[1])[-12:-8] == ["-p", "max_speed:=1.0", "-p", "gains:=[3.0, 4.0]"]


def test_param_files_without_a_section_for_the_node_are_found(tmp_path):
    from mobi_launch.profile import unused_param_files
    a = write(tmp_path, "base:\n  ros__parameters: {x: 1}\n", "a.yaml")
    b = write(tmp_path, "/**:\n  ros__parameters: {x: 1}\n", "b.yaml")
    c = write(tmp_path, "sim:\n  ros__parameters: {x: 1}\n", "c.yaml")
    rn = ResolvedNode(NodeSpec(name="base", module="json"), (a, b, c))
    assert unused_param_files(rn) == [c]


@pytest.mark.parametrize("name", ["robot", "sim"])
def test_shipped_profiles_resolve(name):
    """Every listed module is installed and every parameter file is found, with a section for
    its node (profiles list only nodes that exist)."""
    from mobi_launch.profile import unused_param_files
    for rn in resolve_profile(load_profile(find_profile(name))):
        assert rn.param_files and all(f.is_file() for f in rn.param_files)
        assert unused_param_files(rn) == [], rn.spec.name
