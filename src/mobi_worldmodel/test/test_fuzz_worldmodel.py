"""Fuzz: the ``worldmodel`` node's inputs in-process: pan_tilt/state, stereo/verticals (frame ids,
NaN / +-inf values, covariances not positive definite, no disparity, thousands of edges), odom,
worldmodel/sense goals (pans beyond the head, NaN, thousands of pans, frame names already in the
map), worldmodel/save and worldmodel/load names (path escapes) and map files mutated by
hypothesis (truncated, wrong types, missing keys, garbage bytes, NaN). Each case: no exception, a
counted rejection for garbage, and a refused load leaves the map as it was (nothing half-applied)."""
import json
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from nav_msgs.msg import Odometry
from rclpy.action import GoalResponse
from sensor_msgs.msg import JointState

from mobi_common import fuzz
from mobi_common.fuzz import fuzz_summary  # noqa: F401 - the per-entry-point summary
from mobi_interfaces.action import Sense
from mobi_interfaces.msg import VerticalEdge, VerticalEdgeArray
from mobi_interfaces.srv import LoadMap, SaveMap
from mobi_worldmodel.worldmodel_node import WorldModelCore, WorldModelNode, view_from_edges

PAN_LIMIT = 2.9670597283903604


def _view(pan, rng):
    """A plausible stereo view: edges on the walls y = +-1 ahead, in base_link."""
    xs = np.arange(1.0, 4.0, 0.4)
    xy = np.array([[x, 1.0 if k % 2 else -1.0] for k, x in enumerate(xs)]) + rng.normal(0, 0.005, (len(xs), 2))
    cov = np.array([np.diag([4e-4, 1e-4])] * len(xs))
    disp = 500.0 * 0.3 / xy[:, 0]
    cl = 320 + 500 * (-xy[:, 1]) / xy[:, 0] + disp / 2
    n = len(xs)
    return view_from_edges(pan, 0.0, xy, cov, cl, cl - disp, np.full(n, 100.0), np.full(n, 400.0),
                           np.array([1 if k % 2 else -1 for k in range(n)]), np.full(n, 80.0), np.full(n, 180.0),
                           np.full(n, 100.0), 500.0, 239.5, 0.3, 0.001)


@pytest.fixture(scope="module")
def valid_map():
    rng = np.random.default_rng(3)
    core = WorldModelCore()
    core.add_stop(None, None, [_view(0.0, rng)])
    core.add_stop(np.array([0.4, 0.0, 0.0]), np.diag([1e-4, 1e-4, 1e-5]), [_view(0.0, rng)])
    return core.to_json(["F_0", "F_1"], [[[0.0, 0.0, 0.0], np.eye(3).tolist()], None])


@pytest.fixture(scope="module")
def node(tmp_path_factory, valid_map):
    d = tmp_path_factory.mktemp("maps")
    (d / "good.json").write_text(json.dumps(valid_map))
    with fuzz.in_process(WorldModelNode, {"map_dir": str(d)}) as n:
        r = n._on_load(LoadMap.Request(name="good"), LoadMap.Response())
        assert r.success, r.message
        yield n


@fuzz.fuzz_settings(60)
@given(names=fuzz.mostly(st.permutations(["pan", "tilt"]), st.lists(fuzz.names("pan", "tilt"), max_size=4)),
       pos=fuzz.mostly(st.lists(fuzz.finite_float(-3, 3), min_size=2, max_size=2), fuzz.float_lists(4)),
       vel=fuzz.float_lists(3), stamp=fuzz.stamps())
def test_fuzz_head_state(node, names, pos, vel, stamp):
    m = JointState(name=names, position=pos, velocity=vel)
    fuzz.set_stamp(m.header, stamp)
    before = fuzz.rejected(node)
    with fuzz.no_crash("worldmodel:sub:pan_tilt/state"):
        node._on_state(m)
    ok = "pan" in names and "tilt" in names and len(pos) == len(names)
    if ok:
        vals = [pos[names.index("pan")], pos[names.index("tilt")]]
        if len(vel) == len(names):
            vals += [vel[names.index("pan")], vel[names.index("tilt")]]
        ok = all(math.isfinite(v) for v in vals)
    assert (fuzz.rejected(node) == before) == ok
    assert all(math.isfinite(x) for s in node._states for x in s[1:])


def _edge():
    good = fuzz.finite_float(-5, 5)
    val = fuzz.mostly(good, fuzz.any_float(), odds=10)

    @st.composite
    def build(draw):
        e = VerticalEdge(x=draw(val), y=draw(val), column_left=draw(fuzz.mostly(st.just(300.0), fuzz.any_float())),
                         column_right=draw(fuzz.mostly(st.just(280.0), fuzz.any_float())),
                         contrast=draw(val), grey_left=draw(val), grey_right=draw(val), row_top=draw(val),
                         row_bottom=draw(val), polarity=draw(st.sampled_from([-1, 1, 0, 127, -128])))
        e.covariance = draw(fuzz.mostly(st.just([1e-3, 0.0, 0.0, 1e-3]),
                                        st.lists(fuzz.mostly(fuzz.finite_float(-1, 1), fuzz.any_float()),
                                                 min_size=4, max_size=4)))
        return e
    return build()


MANY = [VerticalEdge(x=1.0, y=0.1 * k, covariance=[1e-3, 0, 0, 1e-3], column_left=300.0, column_right=290.0)
        for k in range(3000)]


@fuzz.fuzz_settings(50)
@given(frame=fuzz.mostly(st.just("base_link"), fuzz.frame_ids("base_link")),
       pan=fuzz.mostly(fuzz.finite_float(-3, 3), fuzz.any_float()), tilt=fuzz.mostly(st.just(0.0), fuzz.any_float()),
       edges=st.one_of(st.lists(_edge(), max_size=8), st.just("many")), stamp=fuzz.stamps())
def test_fuzz_verticals(node, frame, pan, tilt, edges, stamp):
    if edges == "many":
        edges = MANY
    m = VerticalEdgeArray(pan=pan, tilt=tilt, edges=edges)
    m.header.frame_id = frame
    fuzz.set_stamp(m.header, stamp)
    before, n_before = fuzz.rejected(node), node._n_verticals
    with fuzz.no_crash("worldmodel:sub:stereo/verticals"):
        node._on_verticals(m)
    if frame != "base_link" or not (math.isfinite(pan) and math.isfinite(tilt)):
        assert fuzz.rejected(node) == before + 1 and node._n_verticals == n_before, "a bad view was taken"
        return
    arr = node._verticals[-1][4]
    for k in ("xy", "cov", "column_left", "column_right", "contrast"):
        assert np.all(np.isfinite(arr[k])), f"a non-finite {k} was kept"
    assert np.all(arr["column_left"] > arr["column_right"])
    assert len(arr["xy"]) + (fuzz.rejected(node) - before) == len(edges), "an edge neither kept nor counted"


@fuzz.fuzz_settings(60)
@given(stamp=fuzz.stamps(), vals=st.lists(fuzz.mostly(fuzz.finite_float(-10, 10), fuzz.any_float()), min_size=5,
                                          max_size=5),
       frame=fuzz.mostly(st.just("odom"), fuzz.frame_ids("odom")))
def test_fuzz_odom(node, stamp, vals, frame):
    m = Odometry()
    m.header.frame_id = frame
    fuzz.set_stamp(m.header, stamp)
    p = m.pose.pose
    p.position.x, p.position.y, p.orientation.z, p.orientation.w, c = vals
    m.pose.covariance = [c if i in (0, 7, 35) else 0.0 for i in range(36)]
    before = fuzz.rejected(node)
    with fuzz.no_crash("worldmodel:sub:odom"):
        node._on_odom(m)
    if not all(math.isfinite(v) for v in vals) or frame not in ("", "odom"):
        assert fuzz.rejected(node) == before + 1, "a bad odom was taken"


@fuzz.fuzz_settings(100)
@given(name=fuzz.mostly(st.text(max_size=12), st.sampled_from(["F_0", "F_1", "map", "F" * 5000])),
       pans=st.one_of(st.lists(fuzz.mostly(fuzz.finite_float(-3, 3), fuzz.any_float()), max_size=8),
                      st.just([0.1] * 5000)),
       stereo=st.booleans(), sonar=st.booleans())
def test_fuzz_sense_goal(node, name, pans, stereo, sonar):
    g = Sense.Goal(frame_name=name, pan_angles=pans, use_stereo=stereo, use_sonar=sonar)
    before = fuzz.rejected(node)
    with fuzz.no_crash("worldmodel:action:worldmodel/sense"):
        ok = node._on_goal(g) == GoalResponse.ACCEPT
    valid = (all(math.isfinite(p) and abs(p) <= PAN_LIMIT for p in pans) and len(pans) <= 64
             and name not in node.names and name != "map" and len(name) <= 256)
    assert ok == valid, f"sense goal {name[:20]!r} with {len(pans)} pans: accepted={ok}"
    if not valid:
        assert fuzz.rejected(node) == before + 1


def _mutated(valid):
    text = json.dumps(valid)

    def set_path(d, path, value):
        cur = d
        for k in path[:-1]:
            cur = cur[k]
        cur[path[-1]] = value

    def del_path(d, path):
        cur = d
        for k in path[:-1]:
            cur = cur[k]
        del cur[path[-1]]

    paths = [("format",), ("stops",), ("stops", 0), ("stops", 1, "odometry"), ("stops", 1, "odometry", "mean"),
             ("stops", 1, "odometry", "cov"), ("stops", 0, "views"), ("stops", 0, "views", 0, "xy"),
             ("stops", 0, "views", 0, "cov"), ("stops", 0, "views", 0, "R"), ("stops", 0, "views", 0, "pan"),
             ("stops", 0, "views", 0, "polarity"), ("stops", 1, "name"), ("stops", 0, "views", 0, "xy", 0),
             ("stops", 0, "views", 0, "xy", 0, 1), ("stops", 1, "odometry", "mean", 2)]
    junk = st.one_of(st.none(), st.booleans(), st.integers(-5, 5), st.sampled_from(["x", "", "NaN"]),
                     st.lists(st.integers(0, 3), max_size=3), st.just({}), st.floats(allow_nan=True))

    @st.composite
    def build(draw):
        kind = draw(st.sampled_from(["truncate", "bytes", "set", "delete", "nan"]))
        if kind == "truncate":
            return text[: draw(st.integers(0, len(text) - 1))].encode()
        if kind == "bytes":
            b = bytearray(text.encode())
            for _ in range(draw(st.integers(1, 8))):
                b[draw(st.integers(0, len(b) - 1))] = draw(st.integers(0, 255))
            return bytes(b)
        d = json.loads(text)
        path = draw(st.sampled_from(paths))
        if kind == "delete":
            del_path(d, path)
        elif kind == "nan":
            where = draw(st.sampled_from([("stops", 0, "views", 0, "xy", 0, 0), ("stops", 1, "views", 0, "cov", 0, 0, 0),
                                          ("stops", 1, "odometry", "mean", 0), ("stops", 1, "odometry", "cov", 1, 1),
                                          ("stops", 0, "views", 0, "pan"), ("stops", 1, "views", 0, "R", 0, 0)]))
            set_path(d, where, draw(st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1.0])))
        else:
            set_path(d, path, draw(junk))
        return json.dumps(d).encode()
    return build()


@fuzz.fuzz_settings(120)
@given(data=st.data())
def test_fuzz_map_load(node, valid_map, data):
    blob = data.draw(_mutated(valid_map))
    path = __import__("pathlib").Path(node.s.map_dir) / "fuzzed.json"
    path.write_bytes(blob)
    core, names = node.core, list(node.names)
    with fuzz.no_crash("worldmodel:srv:worldmodel/load(map file)"):
        r = node._on_load(LoadMap.Request(name="fuzzed"), LoadMap.Response())
    if r.success:
        est = node.core.estimate()
        assert all(np.all(np.isfinite(p)) for p in est.poses), "a map with non-finite poses was loaded"
        assert all(np.all(np.isfinite(p)) and np.all(np.isfinite(C)) for p, C in est.points.values()), \
            "a map with non-finite points was loaded"
        assert len(set(node.names)) == len(node.names), "a map with a frame name twice was loaded"
        node._on_load(LoadMap.Request(name="good"), LoadMap.Response())      # back to the good one
    else:
        assert "fuzzed.json" in r.message, f"the refusal does not name the file: {r.message}"
        assert "Traceback" not in r.message
        assert node.core is core and node.names == names, "a refused load changed the map"


@fuzz.fuzz_settings(60)
@given(name=st.one_of(st.sampled_from(["", ".", "..", "../x", "/etc/passwd", "a/b", "x\\y", "ok"]),
                      st.text(max_size=20)),
       which=st.sampled_from(["save", "load"]))
def test_fuzz_save_load_names(node, name, which):
    before = fuzz.rejected(node)
    with fuzz.no_crash(f"worldmodel:srv:worldmodel/{which}"):
        if which == "save":
            r = node._on_save(SaveMap.Request(name=name), SaveMap.Response())
        else:
            core = node.core
            r = node._on_load(LoadMap.Request(name=name), LoadMap.Response())
            if not r.success:
                assert node.core is core
    if r.success and which == "save":
        from pathlib import Path
        assert Path(r.path).resolve().parent == Path(node.s.map_dir).resolve()
    if any(c in name for c in "/\\\0") or name in ("", ".", ".."):
        assert not r.success and fuzz.rejected(node) == before + 1
