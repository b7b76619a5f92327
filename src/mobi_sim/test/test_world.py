"""World loader: the shipped world compiles as designed; every rule of WORLD_FORMAT.md refuses a bad
file with the file, the key path and the reason."""
import copy
import math
import subprocess
import sys

import numpy as np
import pytest
import yaml

from mobi_sim.world import World, WorldError, default_world_path, load_world, parse_world

EXAMPLE = yaml.safe_load("""
format: mobi_world/1
name: corridor_example
ceiling: 2.6
materials:
  plaster: {grey: 170, specular: true}
  wood:    {grey: 95,  specular: true}
  brick:   {grey: 120, specular: false}
walls:
  - id: corridor_north
    points: [[0.0, 1.0], [20.0, 1.0]]
    material: plaster
  - id: corridor_south
    points: [[0.0, -1.0], [20.0, -1.0]]
    material: plaster
doors:
  - id: door_101
    wall: corridor_north
    center: 4.0
    width: 0.9
    recess: 0.07
    recess_side: left
    state: closed
    material: wood
    leads_to: office_101
posts:
  - id: pillar_a
    center: [10.0, 0.6]
    radius: 0.12
    material: brick
rooms:
  - id: office_101
    polygon: [[3.5, 1.0], [4.5, 1.0], [4.5, 4.0], [3.5, 4.0]]
halls:
  - id: corridor_1
    polygon: [[0.0, -1.0], [20.0, -1.0], [20.0, 1.0], [0.0, 1.0]]
building:
  id: example_building
  floors: [{id: floor_1, halls: [corridor_1], rooms: [office_101]}]
robot_start: [1.0, 0.0, 0.0]
""")


def write(tmp_path, data, name="w.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data) if not isinstance(data, str) else data)
    return p


def test_core_module_does_not_import_rclpy():
    code = "import sys, mobi_sim.world; assert 'rclpy' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_format_example_compiles_closed_door_geometry(tmp_path):
    w = load_world(write(tmp_path, EXAMPLE))
    assert isinstance(w, World) and w.name == "corridor_example" and w.ceiling == 2.6
    np.testing.assert_allclose(w.robot_start, [1.0, 0.0, 0.0])
    own = {o: s for o, s in zip(w.seg_owner, w.segments)}
    # wall split around the 0.9 m gap centred at 4.0; panel 7 cm behind on the left (+y)
    np.testing.assert_allclose(own["door_101.panel"], [3.55, 1.07, 4.45, 1.07], atol=1e-12)
    np.testing.assert_allclose(own["door_101.jamb_0"], [3.55, 1.0, 3.55, 1.07], atol=1e-12)
    np.testing.assert_allclose(own["door_101.jamb_1"], [4.45, 1.0, 4.45, 1.07], atol=1e-12)
    north = w.segments[[o == "corridor_north" for o in w.seg_owner]]
    np.testing.assert_allclose(sorted(map(tuple, north)), [(0, 1, 3.55, 1), (4.45, 1, 20, 1)], atol=1e-12)
    # the contract's corners: panel-jamb concave, wall-jamb convex (seen from the hall)
    cc = {tuple(np.round(p, 9)) for p, o in zip(w.concave, w.concave_owner) if "door_101" in o}
    cx = {tuple(np.round(p, 9)) for p, o in zip(w.convex, w.convex_owner) if "door_101" in o}
    assert cc == {(3.55, 1.07), (4.45, 1.07)}
    assert cx == {(3.55, 1.0), (4.45, 1.0)}
    # materials per face
    k = w.seg_owner.index("door_101.panel")
    assert w.material_names[w.seg_material[k]] == "wood" and w.seg_grey[k] == 95 and w.seg_specular[k]
    # round post kept as a post
    np.testing.assert_allclose(w.posts, [[10.0, 0.6, 0.12]])
    assert w.post_owner == ["pillar_a"] and w.post_grey[0] == 120 and not w.post_specular[0]
    d = w.doors[0]
    np.testing.assert_allclose(d["center"], [4.0, 1.0])
    np.testing.assert_allclose(d["normal"], [0.0, -1.0], atol=1e-15)
    assert d["leads_to"] == "office_101" and d["state"] == "closed" and d["recess"] == 0.07
    # free wall ends are convex edges with a 360 deg wedge
    ends = {tuple(np.round(p, 9)) for p, o in zip(w.convex, w.convex_owner) if o == "corridor_south"}
    assert ends == {(0.0, -1.0), (20.0, -1.0)}
    # arrays are read-only
    with pytest.raises(ValueError):
        w.segments[0, 0] = 5.0
    assert w.region_of([4.0, 2.0]) == "office_101" and w.region_of([5.0, 0.0]) == "corridor_1"


def test_open_door_is_a_gap_with_convex_ends(tmp_path):
    data = copy.deepcopy(EXAMPLE)
    data["doors"][0]["state"] = "open"
    w = load_world(write(tmp_path, data))
    assert not any(o.startswith("door_101.") for o in w.seg_owner)
    cx = {tuple(np.round(p, 9)) for p, o in zip(w.convex, w.convex_owner) if "door_101" in o}
    assert cx == {(3.55, 1.0), (4.45, 1.0)}
    assert not any("door_101" in o for o in w.concave_owner)


def test_right_side_recess_and_polyline_corners(tmp_path):
    data = copy.deepcopy(EXAMPLE)
    data["walls"][0]["points"] = [[0.0, 1.0], [20.0, 1.0], [20.0, -1.0]]   # L corner at (20, 1)
    data["doors"][0]["recess_side"] = "right"
    data.pop("rooms"); data.pop("halls"); data.pop("building")
    data["doors"][0].pop("leads_to")
    w = load_world(write(tmp_path, data))
    own = {o: s for o, s in zip(w.seg_owner, w.segments)}
    np.testing.assert_allclose(own["door_101.panel"], [3.55, 0.93, 4.45, 0.93], atol=1e-12)
    # the polyline vertex is concave on its inner side (wedge 90 deg) and convex outside
    i = [k for k, p in enumerate(w.concave) if np.allclose(p, [20, 1])]
    j = [k for k, p in enumerate(w.convex) if np.allclose(p, [20, 1])]
    assert len(i) == 1 and len(j) == 1
    da, db = w.concave_wedge[i[0]]
    assert math.isclose(math.atan2(da[0] * db[1] - da[1] * db[0], da @ db), math.pi / 2, abs_tol=1e-12)


def test_square_post_becomes_faces_and_convex_corners(tmp_path):
    data = copy.deepcopy(EXAMPLE)
    data["posts"] = [{"id": "col", "center": [10.0, 0.0], "size": [0.4, 0.2], "yaw": math.pi / 2,
                      "material": "brick"}]
    w = load_world(write(tmp_path, data))
    faces = w.segments[[o == "col" for o in w.seg_owner]]
    assert faces.shape == (4, 4) and w.posts.shape == (0, 3)
    corners = np.array(sorted(map(tuple, np.round(w.convex[[o == "col" for o in w.convex_owner]], 9))))
    np.testing.assert_allclose(corners, [[9.9, -0.2], [9.9, 0.2], [10.1, -0.2], [10.1, 0.2]], atol=1e-9)
    assert not any(o == "col" for o in w.concave_owner)


def test_default_world_has_what_the_brief_asks():
    w = load_world(default_world_path())
    assert w.name == "default_hallway"
    closed = [d for d in w.doors if d["state"] == "closed"]
    opened = [d for d in w.doors if d["state"] == "open"]
    assert len(closed) >= 8 and 1 <= len(opened) <= 3
    assert all(math.isclose(d["recess"], 0.07) for d in w.doors)
    assert all(d["leads_to"] in w.rooms for d in w.doors)
    assert len(w.rooms) >= 8 and set(w.halls) == {"corridor_1", "corridor_2"}
    assert len(w.posts) >= 1
    # every closed door gives two concave panel corners and two convex wall-jamb edges
    for d in closed:
        assert sum(1 for o in w.concave_owner if o.startswith(d["id"] + ".")) == 2
        assert sum(1 for o in w.convex_owner if d["id"] in o) == 2
    # the L-turn: the inner corner (20, 1) is convex from the hall, the outer (22, -1) concave
    assert any(np.allclose(p, [20, 1]) for p in w.convex)
    # ... and concave only on its back, the closed pocket between north_block and hall2_west: that
    # wedge opens north-west, away from both halls (kept by geometry; no sensor in a hall is inside it)
    for p, (da, db) in zip(w.concave, w.concave_wedge):
        if np.allclose(p, [20, 1]):
            bis = da + db
            assert bis[0] < 0 and bis[1] > 0
    assert any(np.allclose(p, [22, -1]) for p in w.concave)
    assert w.region_of(w.robot_start[:2]) == "corridor_1"
    # hallway is long
    xs = w.halls["corridor_1"][:, 0]
    assert xs.max() - xs.min() >= 20.0


def _bad(mutate):
    data = copy.deepcopy(EXAMPLE)
    mutate(data)
    return data


def _set(path, value):
    def f(d):
        node = d
        for k in path[:-1]:
            node = node[k]
        node[path[-1]] = value
    return f


def _del(path):
    def f(d):
        node = d
        for k in path[:-1]:
            node = node[k]
        del node[path[-1]]
    return f


BAD = [
    (_set(["format"], "mobi_world/2"), r"format: expected 'mobi_world/1'"),
    (_del(["walls"]), r": walls: missing"),
    (_set(["walls"], []), r"walls: at least one wall"),
    (_set(["colour"], 3), r"colour: unknown key"),
    (_set(["ceiling"], -1), r"ceiling: must be positive"),
    (_set(["ceiling"], "high"), r"ceiling: must be a finite number"),
    (_set(["materials", "plaster", "grey"], 300), r"materials.plaster.grey: must lie in 0..255"),
    (_set(["materials", "plaster", "specular"], "yes"), r"materials.plaster.specular: must be true or false"),
    (_del(["materials", "plaster", "grey"]), r"materials.plaster.grey: missing"),
    (_set(["walls", 1, "points"], [[0, 0]]), r"walls\[1\].points: fewer than two points"),
    (_set(["walls", 1, "points"], [[0, 0], [0, 0]]), r"walls\[1\].points\[1\]: repeats the previous point"),
    (_set(["walls", 1, "points"], [[0, 0], [1]]), r"walls\[1\].points\[1\]: must be a point"),
    (_set(["walls", 1, "points"], [[0, 0], [1, float("nan")]]), r"walls\[1\].points\[1\]\[1\]: must be a finite"),
    (_set(["walls", 1, "material"], "glass"), r"walls\[1\].material: unknown material 'glass'"),
    (_set(["walls", 1, "id"], "corridor_north"), r"walls\[1\].id: id 'corridor_north' already used at walls\[0\].id"),
    (_set(["posts", 0, "id"], "door_101"), r"posts\[0\].id: id 'door_101' already used"),
    (_set(["rooms", 0, "id"], "corridor_1"), r"halls\[0\].id: id 'corridor_1' already used"),
    (_set(["walls", 0, "thickness"], 0.1), r"walls\[0\].thickness: unknown key"),
    (_set(["doors", 0, "wall"], "nowhere"), r"doors\[0\].wall: unknown wall 'nowhere'"),
    (_set(["doors", 0, "center"], 25.0), r"doors\[0\].center: 25.0 m lies outside wall 'corridor_north'"),
    (_set(["doors", 0, "center"], 19.8), r"doors\[0\]: door .* does not lie wholly inside one segment"),
    (_set(["doors", 0, "width"], 0.0), r"doors\[0\].width: must be positive"),
    (_set(["doors", 0, "recess"], -0.07), r"doors\[0\].recess: must not be negative"),
    (_set(["doors", 0, "recess_side"], "up"), r"doors\[0\].recess_side: must be 'left' or 'right'"),
    (_set(["doors", 0, "state"], "ajar"), r"doors\[0\].state: must be 'closed' or 'open'"),
    (_set(["doors", 0, "leads_to"], "office_999"), r"doors\[0\].leads_to: names no room: 'office_999'"),
    (_set(["doors", 0, "material"], "steel"), r"doors\[0\].material: unknown material 'steel'"),
    (_del(["doors", 0, "width"]), r"doors\[0\].width: missing"),
    (lambda d: d["doors"].append(dict(d["doors"][0], id="door_102", center=4.5)),
     r"doors\[1\]: overlaps door 'door_101' on wall 'corridor_north'"),
    (_set(["posts", 0, "center"], [10.0, 0.95]), r"posts\[0\]: post overlaps 'corridor_north'"),
    (_set(["posts", 0, "center"], [4.0, 1.1]), r"posts\[0\]: post overlaps 'door_101.panel'"),
    (lambda d: d["posts"].__setitem__(0, {"id": "sq", "center": [10.0, 0.9], "size": [0.3, 0.3],
                                          "material": "brick"}), r"posts\[0\]: post overlaps 'corridor_north'"),
    (_set(["posts", 0, "size"], [0.2, 0.2]), r"posts\[0\]: give exactly one of 'radius'"),
    (_del(["posts", 0, "radius"]), r"posts\[0\]: give exactly one of 'radius'"),
    (_set(["posts", 0, "radius"], -0.1), r"posts\[0\].radius: must be positive"),
    (_set(["posts", 0, "yaw"], 0.3), r"posts\[0\].yaw: only a square post"),
    (_set(["rooms", 0, "polygon"], [[0, 0], [1, 0]]), r"rooms\[0\].polygon: fewer than three points"),
    (_set(["rooms", 0, "polygon"], [[0, 0], [2, 2], [2, 0], [0, 1]]), r"rooms\[0\].polygon: edges .* cross"),
    (_set(["rooms", 0, "polygon"], [[0, 0], [1, 1], [2, 2]]), r"rooms\[0\].polygon: zero area"),
    (_set(["halls", 0, "polygon"], [[0, 0], [0, 0], [2, 2]]), r"halls\[0\].polygon: points 0 and 1 coincide"),
    (_set(["building", "floors", 0, "rooms"], ["office_7"]), r"building.floors\[0\].rooms\[0\]: names no room"),
    (_set(["building", "floors", 0, "halls"], ["office_101"]), r"building.floors\[0\].halls\[0\]: names no hall"),
    (_del(["building", "id"]), r"building.id: missing"),
    (_set(["robot_start"], [1.0, 0.0]), r"robot_start: must be \[x, y, yaw\]"),
    (_set(["robot_start"], [1.0, 0.0, "east"]), r"robot_start\[2\]: must be a finite number"),
    (_set(["walls", 0], "a wall"), r"walls\[0\]: must be a mapping"),
]


@pytest.mark.parametrize("mutate,message", BAD)
def test_bad_files_are_refused_with_file_key_and_reason(tmp_path, mutate, message):
    p = write(tmp_path, _bad(mutate), "bad_world.yaml")
    with pytest.raises(WorldError, match=message) as ei:
        load_world(p)
    assert str(ei.value).startswith(f"{p}: ")


def test_unreadable_and_non_yaml_files(tmp_path):
    missing = tmp_path / "nope.yaml"
    with pytest.raises(WorldError, match=rf"{missing}: cannot read"):
        load_world(missing)
    p = write(tmp_path, "walls: [unclosed", "broken.yaml")
    with pytest.raises(WorldError, match=rf"{p}: not valid YAML"):
        load_world(p)
    p = write(tmp_path, "- just\n- a list\n", "list.yaml")
    with pytest.raises(WorldError, match=rf"{p}: \(top level\): must be a mapping"):
        load_world(p)


def test_minimal_file_uses_documented_defaults(tmp_path):
    w = parse_world({"format": "mobi_world/1", "materials": {"m": {"grey": 10}},
                     "walls": [{"id": "w", "points": [[0, 0], [1, 0]], "material": "m"}]}, "mini.yaml")
    assert w.name == "mini" and w.ceiling == 2.6 and w.seg_specular.tolist() == [True]
    np.testing.assert_allclose(w.robot_start, [0, 0, 0])
    assert w.doors == [] and w.rooms == {} and w.posts.shape == (0, 3)


def test_every_shipped_world_loads():
    worlds = sorted(default_world_path().parent.glob("*.yaml"))
    assert len(worlds) >= 2
    for p in worlds:
        w = load_world(p)
        assert len(w.segments) > 0 and w.region_of(w.robot_start[:2]) is not None, p


def test_closed_polyline_room_corners_and_doors():
    w = load_world(default_world_path().parent / "box_room.yaml")
    # the closing vertex (0, 0) is a node like the others: four concave room corners
    corners = {tuple(np.round(p, 9)) for p, o in zip(w.concave, w.concave_owner) if o == "room_walls"}
    assert corners == {(0.0, 0.0), (6.0, 0.0), (6.0, 4.0), (0.0, 4.0)}
    own = {o: s for o, s in zip(w.seg_owner, w.segments)}
    np.testing.assert_allclose(own["door_n.panel"], [3.45, 4.07, 2.55, 4.07], atol=1e-12)  # outside the room
    cx = {tuple(np.round(p, 9)) for p, o in zip(w.convex, w.convex_owner) if "door_e" in o}
    assert cx == {(6.0, 1.55), (6.0, 2.45)}


def test_crossing_walls_make_four_corners():
    w = parse_world({"format": "mobi_world/1", "materials": {"m": {"grey": 100}},
                     "walls": [{"id": "a", "points": [[-2, 0], [2, 0]], "material": "m"},
                               {"id": "b", "points": [[0, -2], [0, 2]], "material": "m"}]}, "x.yaml")
    at0 = [k for k, p in enumerate(w.concave) if np.allclose(p, [0, 0])]
    assert len(at0) == 4 and not any(np.allclose(p, [0, 0]) for p in w.convex)
    assert any(np.allclose(p, [0, 0]) for p in w.verticals)
    assert len(w.convex) == 4   # the four free ends


# ---- visibility by geometry, never by labels (issue 11) ----

def _l_world(hall_polygon):
    """An L-shaped pair of walls meeting at a concave corner (0, 2); the hall polygon may cover all,
    part or none of the free space in front of it."""
    data = {"format": "mobi_world/1", "materials": {"m": {"grey": 150, "specular": True}},
            "walls": [{"id": "north", "points": [[-4.0, 2.0], [0.0, 2.0]], "material": "m"},
                      {"id": "east", "points": [[0.0, 2.0], [0.0, -2.0]], "material": "m"}],
            "robot_start": [-1.5, 0.5, 0.0]}
    if hall_polygon is not None:
        data["halls"] = [{"id": "h", "polygon": hall_polygon}]
    return parse_world(data, "l.yaml")


@pytest.mark.parametrize("hall", [None, [[-4, -2], [-2, -2], [-2, 2], [-4, 2]]],
                         ids=["no_labels", "hall_misses_the_corner"])
def test_a_corner_outside_every_hall_still_echoes(hall):
    from mobi_common.description import load_robot
    from mobi_sim.sonar_model import SonarModel, SonarModelSettings, SonarRing, SonarScene

    w = _l_world(hall)
    assert any(np.allclose(p, [0, 2]) for p in w.concave), "the concave corner must be in the scene"
    model = SonarModel(SonarScene.from_world(w), SonarRing.from_robot(load_robot()),
                       SonarModelSettings(fading_sigma=0.0, noise_rel=0.0))
    S = np.array([[-1.5, 0.5]])
    axis = math.atan2(2 - 0.5, 0 + 1.5)          # pointing at the vertex, 45 deg to both faces
    rd = model.fire_at(S, np.array([axis]), np.random.default_rng(0))[0]
    assert rd.mechanism == "dihedral" and "north" in rd.owner and "east" in rd.owner
    assert rd.range == pytest.approx(math.hypot(1.5, 1.5), abs=1e-9)


def test_a_corner_behind_a_wall_is_hidden_by_geometry():
    """The same corner seen from behind the east wall (outside its wedge) never echoes."""
    from mobi_common.description import load_robot
    from mobi_sim.sonar_model import SonarModel, SonarModelSettings, SonarRing, SonarScene

    w = _l_world(None)
    model = SonarModel(SonarScene.from_world(w), SonarRing.from_robot(load_robot()),
                       SonarModelSettings(fading_sigma=0.0, noise_rel=0.0))
    S = np.array([[1.5, 3.5]])                     # north-east of the corner: the convex side
    axis = math.atan2(2 - 3.5, 0 - 1.5)
    rd = model.fire_at(S, np.array([axis]), np.random.default_rng(0))[0]
    assert rd.mechanism != "dihedral"


def test_default_hallway_echoes_unchanged_by_the_visibility_fix():
    """Noise-free rotational scans at ten places of the default hallway equal those recorded before
    the fix (test/data, made with the label-based rule): the new wedges never echo there."""
    import json
    from pathlib import Path

    from mobi_common.description import load_robot
    from mobi_sim.sonar_model import SonarModel, SonarModelSettings, SonarRing, SonarScene, rotational_scan

    golden = json.loads((Path(__file__).parent / "data" / "default_hallway_echoes_noisefree.json").read_text())
    w = load_world()
    m = SonarModel(SonarScene.from_world(w), SonarRing.from_robot(load_robot()),
                   SonarModelSettings(fading_sigma=0.0, noise_rel=0.0))
    for key, want in golden.items():
        x, y = (float(v) for v in key.split(","))
        rows = rotational_scan(m, (x, y), 0.0, 6, math.radians(5), 1, np.random.default_rng(1))
        got = [[round(r["reading"].range, 6) if np.isfinite(r["reading"].range) else str(r["reading"].range),
                r["reading"].mechanism, r["reading"].owner] for r in rows]
        assert got == want, key
