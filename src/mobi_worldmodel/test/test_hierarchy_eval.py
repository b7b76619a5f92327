"""mobi_worldmodel.hierarchy_eval on synthetic worlds and maps (no simulator runs)."""
import math
from types import SimpleNamespace

import numpy as np
import pytest

from mobi_worldmodel.hierarchy_eval import (CLOSED, KIND_DOOR, KIND_HALL, KIND_WALL, OPEN, UNKNOWN, hall_params,
                                            jsonable, score, truth_hierarchy, wrap_pi)


def corridor_world():
    """A 2 m x 20 m hall along x (y = -1..1), a 2 m x 13 m branch north at x = 20..22, doors on
    y = +1 every 4 m (open at x = 12), one on y = -1 at x = 6, one far up the branch."""
    halls = {"corridor_1": np.array([[0., -1.], [20., -1.], [20., 1.], [0., 1.]]),
             "corridor_2": np.array([[20., -1.], [22., -1.], [22., 12.], [20., 12.]])}
    doors = []
    for x, st in ((4.0, "closed"), (8.0, "closed"), (12.0, "open"), (16.0, "closed")):
        doors.append({"id": f"door_n{int(x)}", "center": np.array([x, 1.0]), "width": 0.9, "state": st,
                      "normal": np.array([0.0, -1.0]), "leads_to": f"room_n{int(x)}"})
    doors.append({"id": "door_s6", "center": np.array([6.0, -1.0]), "width": 0.9, "state": "open",
                  "normal": np.array([0.0, 1.0]), "leads_to": "room_s6"})
    doors.append({"id": "door_b", "center": np.array([20.0, 10.0]), "width": 0.9, "state": "closed",
                  "normal": np.array([1.0, 0.0]), "leads_to": "room_b"})
    return SimpleNamespace(halls=halls, doors=doors)


START = np.array([1.0, 0.0, 0.0])


def path_along(x0=0.0, x1=11.0, n=50):
    return np.column_stack([np.linspace(x0, x1, n), np.zeros(n)])


def test_wrap_pi():
    assert wrap_pi(0.0) == 0.0
    assert wrap_pi(math.pi) == pytest.approx(0.0, abs=1e-12)
    assert wrap_pi(-math.pi / 2) == pytest.approx(math.pi / 2)
    assert wrap_pi(3 * math.pi / 4) == pytest.approx(-math.pi / 4)


def test_hall_params_rectangle_and_rotated():
    p = hall_params([[0, -1], [20, -1], [20, 1], [0, 1]])
    assert p["width"] == pytest.approx(2.0)
    assert p["direction"] == pytest.approx(0.0, abs=1e-12)
    assert p["offset"] == pytest.approx(0.0, abs=1e-12)
    # a north-south hall at x = 20..22: direction pi/2, normal (cos pi, sin pi) = (-1, 0): offset -21
    p = hall_params([[20, -1], [22, -1], [22, 12], [20, 12]])
    assert p["width"] == pytest.approx(2.0)
    assert p["direction"] == pytest.approx(math.pi / 2)
    assert p["offset"] == pytest.approx(-21.0)
    # rotated by 30 deg about the origin and moved
    a = math.radians(30)
    R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    P = np.array([[0, -1.5], [10, -1.5], [10, 1.5], [0, 1.5]]) @ R.T + [2.0, 3.0]
    p = hall_params(P)
    assert p["width"] == pytest.approx(3.0)
    assert p["direction"] == pytest.approx(a)
    nd = np.array([math.cos(a + math.pi / 2), math.sin(a + math.pi / 2)])
    assert p["offset"] == pytest.approx(float(nd @ [2.0, 3.0]))


def test_truth_in_map_from_the_start_pose():
    t = truth_hierarchy(corridor_world(), START)
    h = {x["id"]: x for x in t["halls"]}
    assert h["corridor_1"]["width"] == pytest.approx(2.0)
    assert h["corridor_1"]["offset"] == pytest.approx(0.0, abs=1e-12)
    assert h["corridor_2"]["offset"] == pytest.approx(-20.0)     # x = 21 in the world, 20 in map
    d = {x["id"]: x for x in t["doors"]}
    np.testing.assert_allclose(d["door_n12"]["centre"], [11.0, 1.0])
    assert d["door_n12"]["state"] == OPEN and d["door_n4"]["state"] == CLOSED
    assert d["door_n12"]["hall"] == "corridor_1"
    assert d["door_b"]["hall"] == "corridor_2"
    # a start turned by 90 deg: the hall runs along map y
    t2 = truth_hierarchy(corridor_world(), np.array([1.0, 0.0, math.pi / 2]))
    c1 = next(x for x in t2["halls"] if x["id"] == "corridor_1")
    assert abs(wrap_pi(c1["direction"] - math.pi / 2)) < 1e-9
    d12 = next(x for x in t2["doors"] if x["id"] == "door_n12")
    np.testing.assert_allclose(d12["centre"], [1.0, -11.0], atol=1e-12)


def found_map(t, door_noise=0.02, hall=(2.01, math.radians(0.3), 0.015), name_hall="corridor_1"):
    """WorldObject-like objects: every true door within 12 m of x = 0 in map, offset by door_noise."""
    objs = [SimpleNamespace(kind=KIND_WALL, name="", values=[1.0, math.pi / 2], state=0),
            SimpleNamespace(kind=KIND_HALL, name=name_hall, values=list(hall), state=0)]
    for d in t["doors"]:
        c = d["centre"]
        if abs(c[1]) <= 1.01 and c[0] < 12.0:
            st = d["state"] if d["id"] in ("door_n12", "door_n4") else UNKNOWN
            objs.append(SimpleNamespace(kind=KIND_DOOR, name=d["id"], values=[c[0] + door_noise, c[1], 0.9], state=st))
    return objs


def test_score_perfect_run():
    t = truth_hierarchy(corridor_world(), START)
    s = score(found_map(t), t, path_along())
    h = {x["id"]: x for x in s["halls"]}
    assert h["corridor_1"]["found"] and h["corridor_1"]["passed"] and h["corridor_1"]["matched_by"] == "name"
    assert h["corridor_1"]["width_err_cm"] == pytest.approx(1.0)
    assert h["corridor_1"]["direction_err_deg"] == pytest.approx(0.3)
    assert h["corridor_1"]["offset_err_cm"] == pytest.approx(1.5)
    assert not h["corridor_2"]["found"] and not h["corridor_2"]["passed"]
    sm = s["summary"]
    assert sm["halls_passed"] == 1 and sm["halls_found"] == 1
    # doors within 2 m of the path x = 0..11: n4 (x 3), n8 (7), n12 (11), s6 (5); n16 (15) is 4 m off
    assert sm["doors_passed"] == 4
    assert sm["door_precision"] == 1.0 and sm["door_recall"] == 1.0
    assert sm["door_centre_err_cm_max"] == pytest.approx(2.0)
    assert sm["door_states_sensed"] == 2 and sm["door_state_accuracy"] == 1.0


def test_score_plain_dicts_and_geometry_matching_with_a_flipped_direction():
    t = truth_hierarchy(corridor_world(), START)
    # unnamed hall whose direction is reported near -pi/2 ... pi/2 boundary flipped: the branch
    objs = [{"kind": KIND_HALL, "name": "", "values": [2.02, -math.pi / 2 + math.radians(0.2), 20.03], "state": 0}]
    path = np.vstack([path_along(0, 20), np.column_stack([np.full(20, 20.0), np.linspace(0, 10, 20)])])
    s = score(objs, t, path)
    h = {x["id"]: x for x in s["halls"]}
    assert h["corridor_2"]["found"] and h["corridor_2"]["matched_by"] == "geometry"
    assert h["corridor_2"]["direction_err_deg"] == pytest.approx(0.2)
    assert h["corridor_2"]["offset_err_cm"] == pytest.approx(-3.0)       # the flipped normal: -20.03 vs -20
    assert h["corridor_2"]["width_err_cm"] == pytest.approx(2.0)
    assert not h["corridor_1"]["found"]
    assert s["summary"]["halls_passed"] == 2 and s["summary"]["halls_found"] == 1


def test_hall_outside_the_gate_is_not_found():
    t = truth_hierarchy(corridor_world(), START)
    objs = [{"kind": KIND_HALL, "name": "", "values": [2.0, math.radians(25), 0.0], "state": 0}]
    s = score(objs, t, path_along())
    assert not any(h["found"] for h in s["halls"])
    assert s["summary"]["hall_width_err_cm_max"] is None


def test_doors_false_positive_missed_wrong_state_and_tolerance():
    t = truth_hierarchy(corridor_world(), START)
    objs = [
        {"kind": KIND_DOOR, "name": "door_n4", "values": [3.05, 1.0, 0.9], "state": OPEN},     # wrong state
        {"kind": KIND_DOOR, "name": "door_n8", "values": [7.0, 1.0 + 0.14, 0.9], "state": CLOSED},  # 14 cm: a hit
        {"kind": KIND_DOOR, "name": "door_s6", "values": [5.2, -1.0, 0.9], "state": 0},        # 20 cm: false
        {"kind": KIND_DOOR, "name": "", "values": [9.0, 1.0, 0.9], "state": 0},                # no door there
        {"kind": KIND_DOOR, "name": "far", "values": [15.0, 1.0, 0.9], "state": 0},            # off the path
        {"kind": KIND_DOOR, "name": "dup", "values": [3.02, 1.0, 0.9], "state": 0},            # the nearer of two
    ]
    s = score(objs, t, path_along())
    d = {x["id"]: x for x in s["doors"]}
    assert d["door_n4"]["found"] and d["door_n4"]["found_name"] == "dup"
    assert d["door_n4"]["centre_err_cm"] == pytest.approx(2.0)
    assert d["door_n8"]["found"] and d["door_n8"]["centre_err_cm"] == pytest.approx(14.0)
    assert not d["door_s6"]["found"] and not d["door_n12"]["found"]
    assert d["door_n16"]["found"] and not d["door_n16"]["passed"]
    sm = s["summary"]
    # considered: the 5 found within 2 m of the path (the far one paired with n16, which was not passed, is left out)
    assert sm["doors_found_near"] == 5 and sm["door_true_positives"] == 2
    assert sm["door_precision"] == pytest.approx(2 / 5)
    assert sm["door_recall"] == pytest.approx(2 / 4)
    assert sm["door_states_sensed"] == 1 and sm["door_state_accuracy"] == 1.0   # n8 closed; n4's 'open' was 'dup' lost
    assert len(s["false_doors"]) == 3


def test_state_accuracy_counts_wrong_states():
    t = truth_hierarchy(corridor_world(), START)
    objs = [{"kind": KIND_DOOR, "name": "a", "values": [3.0, 1.0, 0.9], "state": OPEN},
            {"kind": KIND_DOOR, "name": "b", "values": [11.0, 1.0, 0.9], "state": OPEN}]
    s = score(objs, t, path_along())["summary"]
    assert s["door_states_sensed"] == 2 and s["door_state_accuracy"] == 0.5


def test_empty_map_and_empty_path():
    t = truth_hierarchy(corridor_world(), START)
    s = score([], t, path_along())
    assert s["summary"]["door_recall"] == 0.0 and s["summary"]["door_precision"] is None
    assert s["summary"]["halls_found"] == 0
    s = score([], t, np.zeros((0, 2)))
    assert s["summary"]["doors_passed"] == 0 and s["summary"]["door_recall"] is None


def test_jsonable():
    import json
    t = truth_hierarchy(corridor_world(), START)
    s = score(found_map(t), t, path_along())
    out = json.loads(json.dumps(jsonable({"truth": t, "score": s, "nan": float("nan"), "k": np.int64(3)})))
    assert out["nan"] is None and out["k"] == 3
    assert out["truth"]["halls"][0]["polygon"][0] == [-1.0, -1.0]
