"""Launch profiles: which nodes run, as which Python module, with which parameters.

A profile is a YAML data file (``format: mobi_profile/1``)::

    format: mobi_profile/1
    description: sim + base, what runs on the robot's side
    sim_node: sim                 # the node that takes --world / --rate (default: a node named "sim")
    lockstep:                     # optional: the sim advances a period only when these answered it
      participants: [base]        # nodes (or outside programs, e.g. the demo) the sim waits for
      timeout: 2.0                # [s wall] before a silent participant is reported
      on_timeout: continue        # continue (without it; a silent base = stopped motors) | hold
    stop: {sigint_timeout: 5.0, sigterm_timeout: 3.0, sigkill_timeout: 2.0}   # bounded waits [s]
    nodes:                        # start order; stopped in reverse order
      - name: sim                 # ROS node name (-r __node:=sim)
        module: mobi_sim.sim_node # run as `python -m mobi_sim.sim_node --ros-args ...`
        host: robot               # robot | offboard (split deployments)
        params: [pkg://mobi_sim/config/sim.yaml]   # --params-file, in order
        remap: {cmd_vel: teleop/cmd_vel}           # -r from:=to
        parameters: {seed: 1}                      # -p k:=v (after the files: they win)
        use_sim_time: false       # default true; false only for the clock source (the sim)
        restart: never            # never | on-failure
        max_restarts: 3           # with on-failure
        restart_delay: 0.5        # [s] before a restart
        required: true            # when it ends for good, the launcher stops everything
        args: []                  # extra arguments before --ros-args
        ros_args: true            # false: a plain program, no --ros-args part (e.g. a recorder)

Parameter file paths: ``pkg://<package>/<path>`` is resolved in that package's directory (its
source tree when the package is installed editable, which is always current; else its ament
share directory via ament_index_python); a relative path is relative to the profile file.

Parsing (:func:`load_profile`) checks the schema only, so a profile can be read on a machine that
lacks some packages; :func:`resolve_profile` then finds files and modules and fails with an error
naming the profile file and key. This module does not import rclpy.
"""
from __future__ import annotations

import dataclasses
import importlib.util
import re
from pathlib import Path
from typing import Any

import yaml

FORMAT = "mobi_profile/1"
HOSTS = ("robot", "offboard")
RESTART_POLICIES = ("never", "on-failure")
_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_MODULE_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$")
_PARAM_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$")
_TOPIC_RE = re.compile(r"^[~/A-Za-z_][A-Za-z0-9_/~{}]*$")


class ProfileError(ValueError):
    """A profile that cannot be used; the message names the file, the key and the problem."""


@dataclasses.dataclass(frozen=True)
class StopSettings:
    """Bounded waits of the shutdown escalation, per node, in wall seconds."""
    sigint_timeout: float = dataclasses.field(
        default=5.0, metadata={"description": "wait after SIGINT before SIGTERM [s]"})
    sigterm_timeout: float = dataclasses.field(
        default=3.0, metadata={"description": "wait after SIGTERM before SIGKILL [s]"})
    sigkill_timeout: float = dataclasses.field(
        default=2.0, metadata={"description": "wait after SIGKILL before giving up [s]"})

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not 0.0 < v <= 600.0:
                raise ValueError(f"{f.name}: must be a number in (0, 600] seconds, got {v!r}")


@dataclasses.dataclass(frozen=True)
class NodeSpec:
    """One node of a profile: one process ``python -m module --ros-args ...``."""
    name: str
    module: str
    host: str = "robot"
    params: tuple[str, ...] = ()
    remap: tuple[tuple[str, str], ...] = ()
    parameters: tuple[tuple[str, Any], ...] = ()
    use_sim_time: bool = True
    restart: str = "never"
    max_restarts: int = 3
    restart_delay: float = 0.5
    required: bool = False
    args: tuple[str, ...] = ()          # extra arguments before --ros-args (e.g. a recorder's -o DIR)
    ros_args: bool = True               # False: a plain program that takes no --ros-args

    def with_parameters(self, extra: dict[str, Any]) -> "NodeSpec":
        """A copy with ``extra`` parameters set (replacing same-named ones, keeping order)."""
        merged = dict(self.parameters)
        merged.update(extra)
        return dataclasses.replace(self, parameters=tuple(merged.items()))


@dataclasses.dataclass(frozen=True)
class LockstepSpec:
    """The profile's lockstep: who the simulator waits for each control period."""
    participants: tuple[str, ...]
    timeout: float = 2.0
    on_timeout: str = "continue"


@dataclasses.dataclass(frozen=True)
class AuthoritySpec:
    """Command authority (docs/authority.md): the node that checks (the base) and the commanders
    that sign with the run's key."""
    base: str
    commanders: tuple[str, ...]


@dataclasses.dataclass(frozen=True)
class Profile:
    name: str
    path: Path
    description: str
    nodes: tuple[NodeSpec, ...]
    sim_node: str | None
    stop: StopSettings
    lockstep: LockstepSpec | None = None
    authority: AuthoritySpec | None = None

    def node(self, name: str) -> NodeSpec:
        for n in self.nodes:
            if n.name == name:
                return n
        raise KeyError(name)

    def names(self) -> list[str]:
        return [n.name for n in self.nodes]


_NODE_KEYS = {"name", "module", "host", "params", "remap", "parameters", "use_sim_time",
              "restart", "max_restarts", "restart_delay", "required", "args", "ros_args"}
_TOP_KEYS = {"format", "description", "nodes", "sim_node", "stop", "lockstep", "authority"}


def _err(path: Path, key: str, problem: str) -> ProfileError:
    return ProfileError(f"{path}: {key}: {problem}")


def _check_bool(path: Path, key: str, v: Any) -> bool:
    if not isinstance(v, bool):
        raise _err(path, key, f"must be true or false, got {v!r}")
    return v


def _parse_node(path: Path, i: int, raw: Any) -> NodeSpec:
    key = f"nodes[{i}]"
    if not isinstance(raw, dict):
        raise _err(path, key, f"must be a mapping with name and module, got {type(raw).__name__}")
    unknown = sorted(set(map(str, raw)) - _NODE_KEYS)
    if unknown:
        raise _err(path, f"{key}.{unknown[0]}", f"unknown key (allowed: {', '.join(sorted(_NODE_KEYS))})")
    for req in ("name", "module"):
        if req not in raw:
            raise _err(path, f"{key}.{req}", "missing")
    name = raw["name"]
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise _err(path, f"{key}.name", f"must be a ROS node name (letters, digits, _), got {name!r}")
    key = f"nodes[{i}] ({name})"
    module = raw["module"]
    if not isinstance(module, str) or not _MODULE_RE.match(module):
        raise _err(path, f"{key}.module", f"must be a dotted Python module name, got {module!r}")
    host = raw.get("host", "robot")
    if host not in HOSTS:
        raise _err(path, f"{key}.host", f"must be one of {', '.join(HOSTS)}, got {host!r}")
    params = raw.get("params", [])
    if isinstance(params, str):
        params = [params]
    if not isinstance(params, list) or not all(isinstance(p, str) and p for p in params):
        raise _err(path, f"{key}.params", f"must be a list of file paths, got {params!r}")
    remap = raw.get("remap", {}) or {}
    if not isinstance(remap, dict):
        raise _err(path, f"{key}.remap", f"must be a mapping from: to, got {remap!r}")
    for frm, to in remap.items():
        if not isinstance(frm, str) or not _TOPIC_RE.match(frm):
            raise _err(path, f"{key}.remap", f"bad name to remap from: {frm!r}")
        if not isinstance(to, str) or not _TOPIC_RE.match(to):
            raise _err(path, f"{key}.remap.{frm}", f"bad name to remap to: {to!r}")
    parameters = raw.get("parameters", {}) or {}
    if not isinstance(parameters, dict):
        raise _err(path, f"{key}.parameters", f"must be a mapping name: value, got {parameters!r}")
    for pname, pval in parameters.items():
        if not isinstance(pname, str) or not _PARAM_RE.match(pname):
            raise _err(path, f"{key}.parameters", f"bad parameter name {pname!r}")
        try:
            format_param_value(pval)
        except ValueError as e:
            raise _err(path, f"{key}.parameters.{pname}", str(e)) from None
    use_sim_time = _check_bool(path, f"{key}.use_sim_time", raw.get("use_sim_time", True))
    restart = raw.get("restart", "never")
    if restart not in RESTART_POLICIES:
        raise _err(path, f"{key}.restart", f"must be one of {', '.join(RESTART_POLICIES)}, got {restart!r}")
    max_restarts = raw.get("max_restarts", 3)
    if not isinstance(max_restarts, int) or isinstance(max_restarts, bool) or not 0 <= max_restarts <= 1000:
        raise _err(path, f"{key}.max_restarts", f"must be an integer in [0, 1000], got {max_restarts!r}")
    restart_delay = raw.get("restart_delay", 0.5)
    if (not isinstance(restart_delay, (int, float)) or isinstance(restart_delay, bool)
            or not 0.0 <= restart_delay <= 60.0):
        raise _err(path, f"{key}.restart_delay", f"must be a number of seconds in [0, 60], got {restart_delay!r}")
    required = _check_bool(path, f"{key}.required", raw.get("required", False))
    args = raw.get("args", [])
    if not isinstance(args, list) or not all(isinstance(a, str) for a in args):
        raise _err(path, f"{key}.args", f"must be a list of strings, got {args!r}")
    ros_args = _check_bool(path, f"{key}.ros_args", raw.get("ros_args", True))
    return NodeSpec(name=name, module=module, host=host, params=tuple(params),
                    remap=tuple(remap.items()), parameters=tuple(parameters.items()),
                    use_sim_time=use_sim_time, restart=restart, max_restarts=max_restarts,
                    restart_delay=float(restart_delay), required=required, args=tuple(args),
                    ros_args=ros_args)


def parse_profile(data: Any, path: Path) -> Profile:
    """Validate the already-loaded YAML ``data`` of the profile file ``path``."""
    path = Path(path)
    if not isinstance(data, dict):
        raise _err(path, "(top level)", "must be a mapping with format and nodes")
    unknown = sorted(set(map(str, data)) - _TOP_KEYS)
    if unknown:
        raise _err(path, unknown[0], f"unknown key (allowed: {', '.join(sorted(_TOP_KEYS))})")
    if data.get("format") != FORMAT:
        raise _err(path, "format", f"must be {FORMAT!r}, got {data.get('format')!r}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise _err(path, "description", "must be a string")
    nodes_raw = data.get("nodes")
    if not isinstance(nodes_raw, list) or not nodes_raw:
        raise _err(path, "nodes", "must be a non-empty list of nodes")
    nodes = tuple(_parse_node(path, i, n) for i, n in enumerate(nodes_raw))
    seen: set[str] = set()
    for i, n in enumerate(nodes):
        if n.name in seen:
            raise _err(path, f"nodes[{i}].name", f"duplicate node name {n.name!r}")
        seen.add(n.name)
    sim_node = data.get("sim_node", "sim" if "sim" in seen else None)
    if sim_node is not None and sim_node not in seen:
        raise _err(path, "sim_node", f"names no node of this profile: {sim_node!r}")
    stop_raw = data.get("stop", {}) or {}
    if not isinstance(stop_raw, dict):
        raise _err(path, "stop", "must be a mapping of timeouts")
    allowed = {f.name for f in dataclasses.fields(StopSettings)}
    for k in stop_raw:
        if k not in allowed:
            raise _err(path, f"stop.{k}", f"unknown key (allowed: {', '.join(sorted(allowed))})")
    try:
        stop = StopSettings(**stop_raw)
    except ValueError as e:
        raise _err(path, "stop." + str(e).split(":")[0], str(e).split(": ", 1)[1]) from None
    lockstep = _parse_lockstep(path, data.get("lockstep"), sim_node)
    auth = _parse_authority(path, data.get("authority"))
    return Profile(name=path.stem, path=path, description=description, nodes=nodes,
                   sim_node=sim_node, stop=stop, lockstep=lockstep, authority=auth)


def _parse_authority(path: Path, raw: Any) -> AuthoritySpec | None:
    if raw is None:
        return None
    if not isinstance(raw, dict):
        raise _err(path, "authority", "must be a mapping with base and commanders")
    unknown = sorted(set(map(str, raw)) - {"base", "commanders"})
    if unknown:
        raise _err(path, f"authority.{unknown[0]}", "unknown key (allowed: base, commanders)")
    base = raw.get("base", "base")
    if not isinstance(base, str) or not _NAME_RE.match(base):
        raise _err(path, "authority.base", f"must be a node name, got {base!r}")
    # a two-host profile names the nodes of both sides: those it lacks run on the other host
    cmd = raw.get("commanders", [])
    if not isinstance(cmd, list) or not all(isinstance(c, str) and _NAME_RE.match(c) for c in cmd):
        raise _err(path, "authority.commanders", f"must be a list of node names, got {cmd!r}")
    return AuthoritySpec(base=base, commanders=tuple(cmd))


def _parse_lockstep(path: Path, raw: Any, sim_node: str | None) -> LockstepSpec | None:
    if raw is None:
        return None
    if not isinstance(raw, dict):
        raise _err(path, "lockstep", "must be a mapping with participants (and timeout, on_timeout)")
    unknown = sorted(set(map(str, raw)) - {"participants", "timeout", "on_timeout"})
    if unknown:
        raise _err(path, f"lockstep.{unknown[0]}", "unknown key (allowed: on_timeout, participants, timeout)")
    if sim_node is None:
        raise _err(path, "lockstep", "needs a simulator node (sim_node)")
    parts = raw.get("participants")
    if not isinstance(parts, list) or not parts or not all(isinstance(p, str) and _NAME_RE.match(p) for p in parts):
        raise _err(path, "lockstep.participants", f"must be a non-empty list of node names, got {parts!r}")
    if len(set(parts)) != len(parts):
        raise _err(path, "lockstep.participants", f"a name is listed twice: {parts!r}")
    timeout = raw.get("timeout", 2.0)
    if not isinstance(timeout, (int, float)) or isinstance(timeout, bool) or not 0.0 < timeout <= 600.0:
        raise _err(path, "lockstep.timeout", f"must be a number of seconds in (0, 600], got {timeout!r}")
    on_timeout = raw.get("on_timeout", "continue")
    if on_timeout not in ("continue", "hold"):
        raise _err(path, "lockstep.on_timeout", f"must be continue or hold, got {on_timeout!r}")
    return LockstepSpec(participants=tuple(parts), timeout=float(timeout), on_timeout=on_timeout)


def load_profile(path: str | Path) -> Profile:
    """Read and validate a profile file (schema only; see :func:`resolve_profile`)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ProfileError(f"{path}: cannot read: {e.strerror or e}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        raise ProfileError(f"{path}: not valid YAML: {where}{getattr(e, 'problem', None) or e}") from None
    return parse_profile(data, path)


# --- finding things -------------------------------------------------------------------------

def package_dirs(package: str) -> list[Path]:
    """Directories that hold ``package``'s data files, best first.

    The package's source tree when it is importable from one (an editable install: the files
    there are current), then its ament share directory.
    """
    dirs: list[Path] = []
    try:
        spec = importlib.util.find_spec(package)
    except (ImportError, ValueError):
        spec = None
    if spec is not None and spec.submodule_search_locations:
        for loc in spec.submodule_search_locations:
            src = Path(loc).resolve().parent
            if (src / "package.xml").is_file():
                dirs.append(src)
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
        try:
            dirs.append(Path(get_package_share_directory(package)))
        except PackageNotFoundError:
            pass
    except ImportError:
        pass
    return dirs


def resolve_path(ref: str, base_dir: Path) -> Path:
    """``pkg://pkg/rel`` -> a file in the package's directories; relative -> under ``base_dir``.

    Raises FileNotFoundError with the places looked at.
    """
    if ref.startswith("pkg://"):
        rest = ref[len("pkg://"):]
        pkg, _, rel = rest.partition("/")
        if not pkg or not rel:
            raise FileNotFoundError(f"{ref}: must be pkg://<package>/<path>")
        dirs = package_dirs(pkg)
        if not dirs:
            raise FileNotFoundError(f"{ref}: package {pkg!r} is not installed")
        for d in dirs:
            if (d / rel).is_file():
                return (d / rel).resolve()
        raise FileNotFoundError(f"{ref}: not found (looked in {', '.join(str(d) for d in dirs)})")
    p = Path(ref).expanduser()
    if not p.is_absolute():
        p = base_dir / p
    if not p.is_file():
        raise FileNotFoundError(f"{ref}: no such file ({p})")
    return p.resolve()


def module_exists(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


@dataclasses.dataclass(frozen=True)
class ResolvedNode:
    spec: NodeSpec
    param_files: tuple[Path, ...]


def resolve_profile(profile: Profile, check_modules: bool = True) -> list[ResolvedNode]:
    """Find every parameter file and (optionally) every module; errors name file and key."""
    out = []
    for i, n in enumerate(profile.nodes):
        key = f"nodes[{i}] ({n.name})"
        if check_modules and not module_exists(n.module):
            raise _err(profile.path, f"{key}.module",
                       f"no Python module {n.module!r} is installed (list only nodes that exist)")
        files = []
        for j, ref in enumerate(n.params):
            try:
                files.append(resolve_path(ref, profile.path.parent))
            except FileNotFoundError as e:
                raise _err(profile.path, f"{key}.params[{j}]", str(e)) from None
        out.append(ResolvedNode(spec=_match_file_types(n, files), param_files=tuple(files)))
    return out


def file_parameters(files: list[Path], node_name: str) -> dict[str, Any]:
    """The parameters the files give ``node_name`` (``<name>:`` or ``/**:`` sections), flattened
    to dotted names; later files win. Unreadable files give nothing here (rcl reports them)."""
    flat: dict[str, Any] = {}

    def walk(prefix: str, d: dict) -> None:
        for k, v in d.items():
            name = f"{prefix}{k}"
            if isinstance(v, dict):
                walk(name + ".", v)
            else:
                flat[name] = v

    for f in files:
        try:
            data = yaml.safe_load(Path(f).read_text()) or {}
        except (OSError, yaml.YAMLError):
            continue
        if not isinstance(data, dict):
            continue
        for key in ("/**", node_name, "/" + node_name):
            sec = data.get(key)
            if isinstance(sec, dict) and isinstance(sec.get("ros__parameters"), dict):
                walk("", sec["ros__parameters"])
    return flat


def unused_param_files(rn: ResolvedNode) -> list[Path]:
    """Parameter files with no section for this node (``<name>:``, ``/<name>:`` or ``/**:``):
    rcl silently ignores them, which is almost always a renamed node or a wrong file."""
    out = []
    for f in rn.param_files:
        try:
            data = yaml.safe_load(Path(f).read_text()) or {}
        except (OSError, yaml.YAMLError):
            continue
        if isinstance(data, dict) and not any(k in data for k in ("/**", rn.spec.name, "/" + rn.spec.name)):
            out.append(Path(f))
    return out


def _match_file_types(n: NodeSpec, files: list[Path]) -> NodeSpec:
    """Integers given where the parameter file holds a double become doubles (``--set sim.rate=2``
    must not turn a double parameter into an integer one, which the node would refuse)."""
    if not n.parameters:
        return n
    defaults = file_parameters(files, n.name)
    fixed = {}
    for k, v in n.parameters:
        d = defaults.get(k)
        if isinstance(d, float) and isinstance(v, int) and not isinstance(v, bool):
            v = float(v)
        elif (isinstance(d, list) and d and all(isinstance(x, float) for x in d) and isinstance(v, list)
              and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)):
            v = [float(x) for x in v]
        fixed[k] = v
    return dataclasses.replace(n, parameters=tuple(fixed.items()))


def profile_dirs() -> list[Path]:
    return [d / "profiles" for d in package_dirs("mobi_launch")]


def find_profile(name_or_path: str) -> Path:
    """A profile name (``robot``) from mobi_launch's profiles/, or a path to a profile file."""
    p = Path(name_or_path).expanduser()
    if p.suffix in (".yaml", ".yml") or "/" in name_or_path:
        if not p.is_file():
            raise ProfileError(f"{p}: no such profile file")
        return p.resolve()
    dirs = profile_dirs()
    for d in dirs:
        cand = d / f"{name_or_path}.yaml"
        if cand.is_file():
            return cand
    known = sorted({q.stem for d in dirs if d.is_dir() for q in d.glob("*.yaml")})
    raise ProfileError(f"no profile named {name_or_path!r} (known: {', '.join(known) or 'none'}; "
                       f"or give a path to a profile file)")


# --- parameter values and overrides -----------------------------------------------------------

def format_param_value(value: Any) -> str:
    """A value as the YAML text that ``-p name:=TEXT`` parses back to the same typed value.

    Scalars (bool, int, float, str) and homogeneous lists of them, as ROS 2 parameters allow.
    """
    def scalar_ok(v: Any) -> bool:
        return isinstance(v, (bool, int, float, str))

    if isinstance(value, list):
        if not value:
            raise ValueError("an empty list has no parameter type")
        if not all(scalar_ok(v) for v in value):
            raise ValueError(f"a list parameter holds only scalars, got {value!r}")
        kinds = {bool if isinstance(v, bool) else (float if isinstance(v, (int, float)) else str)
                 for v in value}
        if len(kinds) > 1:
            raise ValueError(f"a list parameter holds values of one type, got {value!r}")
        if kinds == {float} and any(isinstance(v, float) for v in value):
            value = [float(v) for v in value]
    elif not scalar_ok(value):
        raise ValueError(f"a parameter is a bool, int, float, string or list of them, got {value!r}")
    text = yaml.safe_dump(value, default_flow_style=True, width=1 << 30).strip()
    if text.endswith("\n..."):
        text = text[: -len("\n...")].strip()
    elif text.endswith("..."):
        text = text[:-3].strip()
    return text


def parse_set(expr: str, profile: Profile) -> tuple[str, str, Any]:
    """``node.param=value`` (value parsed as YAML: 0.5 float, 3 int, true bool, [1, 2] list)."""
    lhs, eq, rhs = expr.partition("=")
    if not eq:
        raise ProfileError(f"--set {expr}: expected node.param=value")
    node, dot, param = lhs.strip().partition(".")
    if not dot or not node or not param:
        raise ProfileError(f"--set {expr}: expected node.param=value (e.g. base.max_speed=0.4)")
    if node not in profile.names():
        raise ProfileError(f"--set {expr}: profile {profile.path} has no node {node!r} "
                           f"(nodes: {', '.join(profile.names())})")
    if not _PARAM_RE.match(param):
        raise ProfileError(f"--set {expr}: bad parameter name {param!r}")
    try:
        value = yaml.safe_load(rhs) if rhs.strip() else ""
    except yaml.YAMLError:
        value = rhs
    if value is None:
        raise ProfileError(f"--set {expr}: a parameter needs a value")
    try:
        format_param_value(value)
    except ValueError as e:
        raise ProfileError(f"--set {expr}: {e}") from None
    return node, param, value


def node_command(python: str, rn: ResolvedNode) -> list[str]:
    """The argv of one node's process."""
    n = rn.spec
    cmd = [python, "-m", n.module, *n.args]
    if not n.ros_args:
        return cmd
    cmd += ["--ros-args", "-r", f"__node:={n.name}"]
    for f in rn.param_files:
        cmd += ["--params-file", str(f)]
    for frm, to in n.remap:
        cmd += ["-r", f"{frm}:={to}"]
    params = dict(n.parameters)
    params.setdefault("use_sim_time", n.use_sim_time)
    for k, v in params.items():
        cmd += ["-p", f"{k}:={format_param_value(v)}"]
    return cmd
