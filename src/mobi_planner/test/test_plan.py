"""mobi_planner.plan: the mobi_plan/1 loader names file and key for every error; round trip."""
import copy
import math
import sys

import numpy as np
import pytest
import yaml

from mobi_planner.plan import (PlanError, default_plan_path, dump_plan, load_plan, parse_plan,
                               plan_to_dict, save_plan)


def good() -> dict:
    return {
        "format": "mobi_plan/1", "name": "t",
        "building": {"id": "b", "halls": ["h1", "h2"]},
        "start": {"hall": "h1", "pose": [1.0, 0.0, 0.0]},
        "halls": [{"id": "h1", "axis": [[0.0, 0.0], [21.0, 0.0]], "width": 2.0},
                  {"id": "h2", "axis": [[21.0, 0.0], [21.0, 12.0]], "width": 2.0}],
        "junctions": [{"id": "j", "connects": [{"hall": "h1", "at": 21.0}, {"hall": "h2", "at": 0.0}]}],
        "doors": [{"id": "d1", "hall": "h1", "at": 12.0, "side": "left", "width": 0.9, "leads_to": "r1",
                   "order": 1, "state": "unknown"},
                  {"id": "d2", "hall": "h2", "at": 5.0, "side": "right", "width": 0.9, "leads_to": "r2"}],
        "rooms": [{"id": "r1", "doors": ["d1"], "size": [4.0, 4.0], "goal_depth": 1.2},
                  {"id": "r2", "doors": ["d2"]}],
    }


def test_good_plan_geometry():
    p = parse_plan(good(), "x.yaml")
    assert p.hall_length("h2") == pytest.approx(12.0, abs=1e-12)
    assert p.hall_heading("h2") == pytest.approx(math.pi / 2, abs=1e-12)
    np.testing.assert_allclose(p.hall_point("h2", 2.0, lateral=1.0), [20.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(p.hall_point("h1", 3.0, lateral=-0.5), [3.0, -0.5], atol=1e-12)
    assert p.locate([20.5, 3.0]) == ("h2", pytest.approx(3.0, abs=1e-12))
    assert p.locate([5.0, 0.4]) == ("h1", pytest.approx(5.0, abs=1e-12))
    assert [d.id for d in p.door_order("h1")] == ["d1"]
    assert p.doors["d2"].order == 1 and p.doors["d2"].state == "unknown"
    assert p.rooms["r2"].goal_depth == pytest.approx(1.2)
    assert p.places() == {"r1": "room", "r2": "room", "d1": "door", "d2": "door", "h1": "hall",
                          "h2": "hall", "j": "junction"}


def test_door_order_sorted_by_at_and_default_ranks():
    d = good()
    d["doors"][1] = {"id": "d2", "hall": "h1", "at": 3.0, "side": "right", "width": 0.9, "leads_to": "r2"}
    del d["doors"][0]["order"]
    p = parse_plan(d, "x.yaml")
    assert [x.id for x in p.door_order("h1")] == ["d2", "d1"]
    assert (p.doors["d2"].order, p.doors["d1"].order) == (1, 2)


def _set(path, value):
    def f(d):
        cur = d
        for k in path[:-1]:
            cur = cur[k]
        if value is _DEL:
            del cur[path[-1]]
        else:
            cur[path[-1]] = value
    return f


_DEL = object()

BAD = [
    (lambda d: d.update(format="mobi_plan/2"), "format"),
    (_set(["halls"], _DEL), "halls: missing"),
    (_set(["start"], _DEL), "start: missing"),
    (lambda d: d.update(colour="red"), "colour: unknown key"),
    (_set(["halls", 0, "axis"], [[0, 0]]), "halls[0].axis"),
    (_set(["halls", 0, "axis"], [[0, 0], [0, 0]]), "halls[0].axis: start and end coincide"),
    (_set(["halls", 0, "width"], -1), "halls[0].width: must be positive"),
    (_set(["halls", 0, "width"], float("nan")), "halls[0].width: must be a finite number"),
    (_set(["halls", 1, "axis"], [[21, 0], [21, float("inf")]]), "halls[1].axis[1][1]"),
    (_set(["halls", 0, "width"], "wide"), "halls[0].width"),
    (_set(["halls", 1, "id"], "h1"), "halls[1].id: id 'h1' already used"),
    (_set(["doors", 0, "id"], "h1"), "doors[0].id: id 'h1' already used"),
    (_set(["halls", 0, "extra"], 1), "halls[0].extra: unknown key"),
    (_set(["doors", 1, "hall"], "corridor_9"), "doors[1].hall: unknown hall 'corridor_9'"),
    (_set(["doors", 0, "at"], 21.5), "doors[0].at: 21.5 m lies outside hall 'h1'"),
    (_set(["doors", 0, "at"], -0.2), "doors[0].at"),
    (_set(["doors", 0, "side"], "up"), "doors[0].side: must be one of left, right"),
    (_set(["doors", 0, "state"], "ajar"), "doors[0].state: must be one of open, closed, unknown"),
    (_set(["doors", 0, "width"], True), "doors[0].width: must be a finite number"),
    (_set(["doors", 0, "order"], 0), "doors[0].order: must be at least 1"),
    (_set(["doors", 0, "order"], 1.5), "doors[0].order: must be an integer"),
    (_set(["doors", 0, "leads_to"], "r2"), "rooms[0].doors[0]: door 'd1' leads to 'r2'"),
    (_set(["doors", 0, "leads_to"], "nowhere"), "rooms[0].doors[0]"),
    (_set(["rooms", 0, "doors"], ["d9"]), "rooms[0].doors[0]: unknown door 'd9'"),
    (_set(["rooms", 0, "doors"], []), "rooms[0].doors: a room is reached"),
    (_set(["rooms", 1, "doors"], ["d2", "d2"]), "rooms[1].doors[1]: door 'd2' listed twice"),
    (_set(["rooms", 0, "size"], [4.0, 0.0]), "rooms[0].size[1]: must be positive"),
    (_set(["rooms", 0, "goal_depth"], -1), "rooms[0].goal_depth"),
    (_set(["rooms", 0], {"id": "r1", "doors": ["d1"], "sizes": [1, 1]}), "rooms[0].sizes: unknown key"),
    (lambda d: d["rooms"].pop(1), "doors[1].leads_to: unknown room 'r2'"),
    (_set(["junctions", 0, "connects", 1, "hall"], "h9"), "junctions[0].connects[1].hall: unknown hall"),
    (_set(["junctions", 0, "connects", 1, "hall"], "h1"), "junctions[0].connects[1].hall: hall 'h1' appears twice"),
    (_set(["junctions", 0, "connects", 0, "at"], 30.0), "junctions[0].connects[0].at"),
    (_set(["junctions", 0, "connects"], [{"hall": "h1", "at": 1.0}]), "junctions[0].connects: a junction"),
    (_set(["junctions"], []), "halls[1]: hall 'h2' cannot be reached"),
    (_set(["start", "hall"], "h3"), "start.hall: unknown hall 'h3'"),
    (_set(["start", "pose"], [1.0, 0.0]), "start.pose: must be a list of 3 numbers"),
    (_set(["start", "pose"], [1.0, 5.0, 0.0]), "start.pose: (1.0, 5.0) is not in hall 'h1'"),
    (_set(["building", "halls"], ["h1"]), "halls[1].id: hall 'h2' is not listed in building.halls"),
    (_set(["building", "halls"], ["h1", "h2", "h9"]), "building.halls[2]: unknown hall"),
    (_set(["doors", 0], "door"), "doors[0]: must be a mapping"),
    (_set(["halls"], {}), "halls: must be a list"),
    (lambda d: d["doors"].append({"id": "d3", "hall": "h2", "at": 2.0, "side": "left", "width": 0.9,
                                  "leads_to": "r1"}), "doors[2].leads_to: room 'r1' does not list door 'd3'"),
]


@pytest.mark.parametrize("mutate, expected", BAD, ids=[e for _, e in BAD])
def test_errors_name_file_and_key(mutate, expected):
    d = copy.deepcopy(good())
    mutate(d)
    with pytest.raises(PlanError) as e:
        parse_plan(d, "plans/x.yaml")
    assert str(e.value).startswith("plans/x.yaml: ")
    assert expected in str(e.value)


def test_order_must_follow_at():
    d = good()
    d["doors"].append({"id": "d3", "hall": "h1", "at": 5.0, "side": "left", "width": 0.9,
                       "leads_to": "r2", "order": 2})
    d["rooms"][1]["doors"] = ["d2", "d3"]
    with pytest.raises(PlanError, match=r"x.yaml: doors\[2\].order: order 2 at 5.0 m comes before 'd1'"):
        parse_plan(d, "x.yaml")


def test_file_errors(tmp_path):
    with pytest.raises(PlanError, match=r"nope.yaml: cannot read"):
        load_plan(tmp_path / "nope.yaml")
    f = tmp_path / "bad.yaml"
    f.write_text("format: [unclosed\n")
    with pytest.raises(PlanError, match=r"bad.yaml: not valid YAML"):
        load_plan(f)
    f.write_text("- a list\n")
    with pytest.raises(PlanError, match=r"bad.yaml: \(top level\): must be a mapping"):
        load_plan(f)


def test_round_trip(tmp_path):
    p = parse_plan(good(), "x.yaml")
    f = save_plan(p, tmp_path / "p.yaml", header="a header\nsecond line")
    text = f.read_text()
    assert text.startswith("# a header\n# second line\n")
    q = load_plan(f)
    assert plan_to_dict(q) == plan_to_dict(p)
    assert yaml.safe_load(dump_plan(q)) == plan_to_dict(p)


def test_shipped_default_plan_loads():
    p = load_plan(default_plan_path())
    assert p.name == "default_hallway"
    assert p.start.hall == "corridor_1"
    d = p.doors["door_105"]
    assert (d.hall, d.side, d.order) == ("corridor_1", "left", 5)
    assert d.at == pytest.approx(12.0, abs=0.5)


def test_pure_module_imports_no_rclpy():
    import subprocess

    code = ("import sys, mobi_planner.plan, mobi_planner.route, mobi_planner.draft, "
            "mobi_planner.synthetic, mobi_planner.cli; print('rclpy' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
