"""Fuzz: the loaders of world, plan and bag files with hypothesis-mutated copies of real files
(truncated, bytes changed, keys deleted, values of the wrong type), in-process and through the
command line. A file that cannot be used is refused with an error naming the file (and the key or
offset), never another exception and never a traceback; a bag damaged but readable plays its
readable part. (Map files: src/mobi_worldmodel/test/test_fuzz_worldmodel.py.)"""
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st
from rosbags.typesys import Stores, get_typestore

from mobi_common import fuzz
from mobi_common.fuzz import fuzz_summary  # noqa: F401 - the per-entry-point summary

ROOT = Path(__file__).resolve().parent.parent
WORLD = ROOT / "src/mobi_sim/worlds/two_doors.yaml"
PLAN = ROOT / "src/mobi_planner/plans/two_doors.yaml"


def _walk(d, path=()):
    yield path
    if isinstance(d, dict):
        for k, v in d.items():
            yield from _walk(v, path + (k,))
    elif isinstance(d, list):
        for i, v in enumerate(d[:3]):
            yield from _walk(v, path + (i,))


def mutated_yaml(text: str):
    """Copies of a YAML file: truncated, bytes replaced, a key deleted or a value of another type."""
    doc = yaml.safe_load(text)
    paths = [p for p in _walk(doc) if p]
    junk = st.one_of(st.none(), st.booleans(), st.integers(-3, 3), st.sampled_from(["", "x", ".nan", "-.inf"]),
                     st.floats(allow_nan=True), st.lists(st.integers(), max_size=2), st.just({"a": 1}),
                     st.just([[1.0, 2.0]] * 3))

    @st.composite
    def build(draw):
        kind = draw(st.sampled_from(["truncate", "bytes", "delete", "retype", "retype", "delete"]))
        if kind == "truncate":
            return text.encode()[: draw(st.integers(0, len(text.encode()) - 1))]
        if kind == "bytes":
            b = bytearray(text.encode())
            for _ in range(draw(st.integers(1, 6))):
                b[draw(st.integers(0, len(b) - 1))] = draw(st.integers(0, 255))
            return bytes(b)
        d = yaml.safe_load(text)
        path = draw(st.sampled_from(paths))
        cur = d
        for k in path[:-1]:
            cur = cur[k]
        if kind == "delete":
            del cur[path[-1]]
        else:
            cur[path[-1]] = draw(junk)
        return yaml.safe_dump(d).encode()
    return build()


def _check_refusal(e: Exception, path: Path) -> None:
    assert str(path) in str(e) or path.name in str(e), f"the error does not name the file: {e}"


@fuzz.fuzz_settings(150)
@given(blob=mutated_yaml(WORLD.read_text()))
def test_fuzz_world_loader(tmp_path_factory, blob):
    from mobi_sim.world import WorldError, load_world
    p = tmp_path_factory.getbasetemp() / "fuzz_world.yaml"
    p.write_bytes(blob)
    with fuzz.no_crash("file:world (mobi_sim.world.load_world)"):
        try:
            w = load_world(p)
        except WorldError as e:
            _check_refusal(e, p)
            return
    assert w.name is not None


@fuzz.fuzz_settings(150)
@given(blob=mutated_yaml(PLAN.read_text()))
def test_fuzz_plan_loader(tmp_path_factory, blob):
    from mobi_planner.plan import PlanError, load_plan
    p = tmp_path_factory.getbasetemp() / "fuzz_plan.yaml"
    p.write_bytes(blob)
    with fuzz.no_crash("file:plan (mobi_planner.plan.load_plan)"):
        try:
            plan = load_plan(p)
        except PlanError as e:
            _check_refusal(e, p)
            return
    plan.places()


@pytest.fixture(scope="module")
def good_bag(tmp_path_factory):
    from mobi_bag.storage import BagWriter
    ts = get_typestore(Stores.ROS2_JAZZY)
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    d = tmp_path_factory.mktemp("bag") / "good"
    with BagWriter(d, chunk_size=600) as w:
        h = w.add_topic("/fuzz", "std_msgs/msg/Header")
        for k in range(60):
            w.write(h, 1_000_000 * (k + 1), ts.serialize_cdr(Header(stamp=Time(sec=k, nanosec=0), frame_id=f"f{k}"),
                                                           "std_msgs/msg/Header"))
    return d


def _bag_file(d: Path) -> Path:
    return next(p for p in d.iterdir() if p.suffix == ".mcap")


@fuzz.fuzz_settings(120)
@given(data=st.data())
def test_fuzz_bag_reader(tmp_path_factory, good_bag, data):
    import shutil
    from mobi_bag.storage import BagError, open_bag
    src = _bag_file(good_bag).read_bytes()
    kind = data.draw(st.sampled_from(["truncate", "bytes", "bytes", "zero_tail", "metadata"]))
    d = tmp_path_factory.getbasetemp() / "fuzz_bag"
    shutil.rmtree(d, ignore_errors=True)
    shutil.copytree(good_bag, d)
    f = _bag_file(d)
    if kind == "truncate":
        f.write_bytes(src[: data.draw(st.integers(0, len(src) - 1))])
    elif kind == "zero_tail":
        n = data.draw(st.integers(1, len(src)))
        f.write_bytes(src[:-n] + bytes(n))
    elif kind == "bytes":
        b = bytearray(src)
        for _ in range(data.draw(st.integers(1, 10))):
            b[data.draw(st.integers(0, len(b) - 1))] = data.draw(st.integers(0, 255))
        f.write_bytes(bytes(b))
    else:
        m = d / "metadata.yaml"
        text = m.read_text()
        m.write_text(text[: data.draw(st.integers(0, len(text)))] + data.draw(st.sampled_from(["", ": [", "\0", "x: 1"])))
    with fuzz.no_crash("file:bag (mobi_bag.storage.open_bag + messages)"):
        try:
            bag = open_bag(d)
            n = sum(1 for _ in bag.messages())
        except BagError as e:
            assert "mcap" in str(e) or "metadata" in str(e) or str(d) in str(e), f"the error names no file: {e}"
            return
    assert n <= 60
    for p in bag.problems:
        assert "offset" in str(p) or "metadata" in str(p) or ".mcap" in str(p), f"a problem without a place: {p}"


def _cli(args, tmp):
    env = dict(os.environ)
    return subprocess.run([sys.executable, "-m", "mobi_launch.cli", *args], capture_output=True, text=True,
                          timeout=120, env=env, cwd=tmp)


@fuzz.fuzz_settings(4)
@given(world=mutated_yaml(WORLD.read_text()), plan=mutated_yaml(PLAN.read_text()))
def test_fuzz_files_through_the_cli(tmp_path_factory, world, plan):
    """mobi plan draft WORLD and mobi plan check PLAN: a refused file exits 2 naming it, no traceback."""
    from mobi_planner.plan import PlanError, load_plan
    from mobi_sim.world import WorldError, load_world
    tmp = tmp_path_factory.getbasetemp()
    w, p = tmp / "cli_world.yaml", tmp / "cli_plan.yaml"
    w.write_bytes(world)
    p.write_bytes(plan)
    for what, path, args, loader, err in (("world", w, ["plan", "draft", str(w), "--out", str(tmp / "drafted.yaml")],
                                           load_world, WorldError),
                                          ("plan", p, ["plan", "check", str(p)], load_plan, PlanError)):
        try:
            loader(path)
            bad = False
        except err:
            bad = True
        with fuzz.no_crash(f"cli:mobi plan {args[1]} ({what} file)"):
            r = _cli(args, tmp)
        assert "Traceback" not in r.stderr + r.stdout, r.stderr
        if bad:
            assert r.returncode == 2 and path.name in r.stderr, (r.returncode, r.stderr)


def test_fuzz_bag_info_cli(tmp_path, good_bag):
    """mobi bag info on a truncated bag and on garbage: the file and offset named, no traceback
    (docs/bags.md: exit 1 for a damaged bag whose readable part is shown, 2 when nothing is readable)."""
    import shutil
    for name, cut, code in (("truncated", 0.6, 1), ("garbage", None, 2)):
        d = tmp_path / name
        shutil.copytree(good_bag, d)
        f = _bag_file(d)
        f.write_bytes(f.read_bytes()[: int(len(f.read_bytes()) * cut)] if cut else b"\x89garbage" * 50)
        with fuzz.no_crash("cli:mobi bag info (bag file)"):
            r = _cli(["bag", "info", str(d)], tmp_path)
        assert "Traceback" not in r.stderr + r.stdout, r.stderr
        assert r.returncode == code and f.name in r.stderr + r.stdout and "offset" in r.stderr + r.stdout, (r.returncode, r.stderr)
