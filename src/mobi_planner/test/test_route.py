"""mobi_planner.route: hierarchical routes in the default plan, closed doors, NoRoute reasons, and
equality with flat A* on a synthetic building."""

import pytest

from mobi_planner.draft import Blur, draft_plan
from mobi_planner.plan import default_plan_path, load_plan, parse_plan, plan_to_dict
from mobi_planner.route import NoRoute, Station, flat_astar, goal_point, plan_route
from mobi_planner.synthetic import grid_building, random_room_queries
from mobi_sim.world import default_world_path


@pytest.fixture(scope="module")
def plan():
    return load_plan(default_plan_path())


@pytest.fixture(scope="module")
def exact():
    return draft_plan(default_world_path(), blur=Blur.none())


def test_start_to_office_105(plan):
    r = plan_route(plan, plan.start_station(), "office_105")
    assert r.levels["building"] == ["corridor_1"]
    assert [(s.kind, s.id) for s in r.levels["hall"]] == [("start", "start"), ("door", "door_105")]
    assert (r.goal_door, r.goal_room) == ("door_105", "office_105")
    start_at = plan.start_station()[1]
    assert r.cost == pytest.approx(plan.doors["door_105"].at - start_at, abs=1e-9)


def test_start_to_office_201_turns_at_the_junction(exact):
    r = plan_route(exact, None, "office_201")
    assert r.levels["building"] == ["corridor_1", "corridor_2"]
    assert r.levels["hall"] == [
        Station("corridor_1", 1.0, "start", "start"),
        Station("corridor_1", 20.0, "junction", "j_corridor_1_corridor_2"),
        Station("corridor_2", 1.0, "junction", "j_corridor_1_corridor_2"),
        Station("corridor_2", 5.0, "door", "door_201"),
    ]
    assert r.cost == pytest.approx(19.0 + 4.0, abs=1e-9)
    assert r.goal_door == "door_201"
    f = flat_astar(exact, None, "office_201")
    assert f.levels == r.levels and f.cost == pytest.approx(r.cost, abs=1e-12)
    assert r.expanded < f.expanded
    # 1.2 m into office_201 behind the door on corridor_2's right (east): x = 21 + 1 + 1.2
    assert goal_point(exact, r) == pytest.approx([23.2, 4.0], abs=1e-9)


def test_other_goal_kinds(exact):
    r = plan_route(exact, None, ("corridor_2", 3.0))
    assert r.levels["hall"][-1] == Station("corridor_2", 3.0, "pose", "corridor_2@3.00")
    assert r.cost == pytest.approx(21.0)
    assert plan_route(exact, None, "corridor_2").cost == pytest.approx(19.0 + 5.5)
    assert plan_route(exact, None, "door_107").cost == pytest.approx(15.0)
    back = plan_route(exact, "office_203", "office_102")
    assert back.levels["building"] == ["corridor_2", "corridor_1"]
    assert back.cost == pytest.approx(8.0 + 16.5)


def _two_door_plan(state="unknown"):
    d = plan_to_dict(draft_plan(default_world_path(), blur=Blur.none()))
    # office_201 gets a second door, further up corridor_2
    d["doors"].append({"id": "door_201b", "hall": "corridor_2", "at": 11.0, "side": "right",
                       "width": 0.9, "leads_to": "office_201", "state": state, "order": 3})
    next(r for r in d["rooms"] if r["id"] == "office_201")["doors"].append("door_201b")
    return parse_plan(d, "two_doors")


def test_closed_door_forces_the_other_door():
    p = _two_door_plan()
    assert plan_route(p, None, "office_201").goal_door == "door_201"
    r = plan_route(p, None, "office_201", closed_doors={"door_201"})
    assert r.goal_door == "door_201b"
    assert r.cost == pytest.approx(19.0 + 10.0)
    assert flat_astar(p, None, "office_201", closed_doors={"door_201"}).goal_door == "door_201b"
    with pytest.raises(NoRoute) as e:
        plan_route(p, None, "office_201", closed_doors={"door_201", "door_201b"})
    assert "every door of office_201 is closed" in e.value.reason
    assert "door_201 (reported closed)" in e.value.reason


def test_door_closed_in_the_plan():
    p = _two_door_plan(state="closed")
    with pytest.raises(NoRoute, match=r"door_201b \(closed in the plan\)"):
        plan_route(p, None, "office_201", closed_doors={"door_201"})


def test_unknown_place_suggests_names(plan):
    with pytest.raises(NoRoute) as e:
        plan_route(plan, None, "ofice_105")
    assert "unknown place 'ofice_105'" in e.value.reason and "office_105" in e.value.reason
    with pytest.raises(NoRoute, match="unknown hall 'corridor_9'"):
        plan_route(plan, ("corridor_9", 1.0), "office_105")
    with pytest.raises(NoRoute, match="outside hall"):
        plan_route(plan, None, ("corridor_1", 99.0))


def test_unreachable_hall():
    d = plan_to_dict(draft_plan(default_world_path(), blur=Blur.none()))
    p = parse_plan(d, "x")
    # bypass the loader's connectivity rule to check the search's own reason
    object.__setattr__(p, "junctions", {})
    p._cache.clear()
    with pytest.raises(NoRoute, match="not reachable"):
        plan_route(p, None, "office_201")
    with pytest.raises(NoRoute, match="not reachable"):
        flat_astar(p, None, "office_201")


@pytest.mark.parametrize("n_rooms, seed", [(300, 0), (2000, 1)])
def test_hierarchical_equals_flat_on_synthetic(n_rooms, seed):
    p = grid_building(n_rooms, seed=seed)
    qs = random_room_queries(p, 60, seed=seed)
    eh = ef = 0
    for s, g in qs:
        a, b = plan_route(p, s, g), flat_astar(p, s, g)
        assert a.cost == pytest.approx(b.cost, rel=1e-12, abs=1e-9)
        assert a.goal_room == b.goal_room == g
        assert a.levels["building"][0] == s[0]
        eh, ef = eh + a.expanded, ef + b.expanded
    assert eh < 0.2 * ef


def test_blurred_sketch_still_exact():
    # junction ends that do not coincide in a sketch: the weighted heuristic keeps A* exact
    p = draft_plan(default_world_path().parent / "t_junction.yaml", seed=5)
    for goal in p.rooms:
        for start in list(p.doors) + ["start"]:
            assert plan_route(p, start, goal).cost == pytest.approx(flat_astar(p, start, goal).cost,
                                                                     abs=1e-9)
