"""The planner's path level (mobi_planner.mission): the plan carried into map and re-aligned on the
found hall, doors found replacing the sketch's, where to sense from the predicted uncertainty,
clearance from what the world model found."""
from __future__ import annotations

import math
from types import SimpleNamespace as NS

import numpy as np
import pytest

from mobi_base.odometry import OdometrySettings
from mobi_planner import mission as M
from mobi_planner.plan import load_plan


@pytest.fixture(scope="module")
def plan():
    return load_plan()


def test_plan_halls_in_map_start_at_the_robot(plan):
    frames = M.halls_in_map(plan)
    f = frames[plan.start.hall]
    at, lat = f.locate(np.zeros(2))            # map's origin = where the robot was put down
    h = plan.halls[plan.start.hall]
    at_s, lat_s = h.project(plan.start.pose[:2])
    assert at == pytest.approx(at_s, abs=1e-9) and lat == pytest.approx(lat_s, abs=1e-9)
    assert f.length == pytest.approx(h.length)


def test_realign_keeps_distances_along_and_takes_the_found_line(plan):
    f = M.halls_in_map(plan)["corridor_1"]
    g = M.realign(f, direction=0.0, offset=0.05, width=2.0)
    assert g.found and g.width == 2.0 and g.length == f.length
    assert g.axis == pytest.approx([1.0, 0.0]) or g.axis == pytest.approx([-1.0, 0.0])
    # every point of the re-aligned axis is on the found centreline y = 0.05
    for at in (0.0, 5.0, 20.0):
        assert g.point(at)[1] == pytest.approx(0.05, abs=1e-12)
    # the middle stays where the sketch had it along the hall
    assert g.point(f.length / 2)[0] == pytest.approx(f.point(f.length / 2)[0], abs=1e-9)
    # a found direction given the other way round (mod pi) keeps the plan's sense
    h = M.realign(f, direction=math.pi - 1e-3, offset=-0.05, width=2.0)
    assert float(h.axis @ f.axis) > 0


def test_found_doors_replace_the_sketch(plan):
    frames = M.halls_in_map(plan)
    pred = M.predicted_door(plan, frames, "door_105")
    assert not pred.found and pred.state == M.STATE_UNKNOWN
    assert pred.normal @ frames["corridor_1"].left == pytest.approx(1.0)        # left side: north
    wall = NS(kind=M.KIND_WALL, id=1, values=[1.0, math.pi / 2], geometry=[0, 1, 20, 1])
    door = NS(kind=M.KIND_DOOR, id=2, name="door_105", values=[11.0, 1.0, 0.9], state=M.STATE_OPEN,
              geometry=[11.0, 1.0, 10.55, 1.0, 11.45, 1.0, 11.0, 2.0])
    found = M.doors_from_objects([wall, door])
    d = found["door_105"]
    assert d.found and d.state == M.STATE_OPEN
    assert d.centre == pytest.approx([11.0, 1.0]) and d.normal == pytest.approx([0.0, 1.0], abs=1e-12)
    path = M.door_path(d, 1.2)
    assert path[0] == pytest.approx([11.0, 1.0 - M.PathSettings().approach])
    assert M.goal_pose(d, 1.2) == pytest.approx([11.0, 2.2, math.pi / 2])


def test_sense_spacing_comes_from_the_predicted_uncertainty():
    odo = OdometrySettings()
    s = M.PathSettings(sense_sigma=0.03, min_spacing=0.5, max_spacing=4.0)
    small = np.diag([1e-6, 1e-6, 1e-8])
    L = M.sense_spacing(small, 0.0, odo, s)
    assert s.min_spacing < L < s.max_spacing
    assert M.predicted_sigma(small, 0.0, L, odo) == pytest.approx(0.03, rel=0.02)
    # already uncertain: a shorter leg; very uncertain: the shortest
    mid = np.diag([2e-4, 2e-4, 1e-5])
    assert M.sense_spacing(mid, 0.0, odo, s) < L
    assert M.sense_spacing(np.diag([1e-2, 1e-2, 1e-3]), 0.0, odo, s) == s.min_spacing
    # a looser bound: the longest
    assert M.sense_spacing(small, 0.0, odo, M.PathSettings(sense_sigma=1.0)) == M.PathSettings().max_spacing


def test_next_stop_merges_a_short_tail():
    s = M.PathSettings(merge_tail=0.6)
    assert M.next_stop(0.0, 10.0, 2.0, s) == 2.0
    assert M.next_stop(8.0, 10.0, 2.0, s) == 10.0
    assert M.next_stop(7.5, 10.0, 2.0, s) == 10.0        # 2.5 <= 2 + 0.6
    assert M.next_stop(10.0, 3.0, 2.0, s) == 8.0


def test_a_hall_not_found_yet_is_crossed_in_even_legs_of_at_most_map_spacing():
    """A 2.25 m branch from its junction to its door: with the uncertainty's 2.5 m it is one leg
    (both stops at its ends); not found yet, two legs of 1.125 m, the middle stop between them."""
    s = M.PathSettings(map_spacing=1.2, merge_tail=0.6)
    assert M.leg_spacing(2.5, True, s) == (2.5, False)
    assert M.leg_spacing(1.0, False, s) == (1.0, False)     # the uncertainty asks for less anyway
    sp, even = M.leg_spacing(2.5, False, s)
    assert (sp, even) == (1.2, True)
    assert M.next_stop(0.0, 2.25, 2.5, s) == 2.25
    first = M.next_stop(0.0, 2.25, sp, s, even=even)
    assert first == pytest.approx(1.125)
    assert M.next_stop(first, 2.25, sp, s, even=even) == 2.25
    # evenly split: no leg longer than map_spacing + merge_tail, none shorter than the others
    at, legs = 0.0, []
    while at != 7.0:
        nxt = M.next_stop(at, 7.0, sp, s, even=True)
        legs.append(nxt - at)
        at = nxt
    assert len(legs) == 6 and max(legs) - min(legs) < 1e-9
    at, legs = 5.0, []                     # backwards along the hall
    while at != 1.0:
        nxt = M.next_stop(at, 1.0, sp, s, even=True)
        legs.append(nxt - at)
        at = nxt
    assert len(legs) == 3 and all(leg == pytest.approx(-4.0 / 3) for leg in legs)


def test_clear_lateral_steps_around_a_post():
    f = M.HallFrame("h", np.array([0.0, 0.0]), np.array([1.0, 0.0]), 2.0, 20.0)
    walls = [(np.array([0.0, 1.0]), np.array([20.0, 1.0])), (np.array([0.0, -1.0]), np.array([20.0, -1.0]))]
    s = M.PathSettings(radius=0.325, margin=0.1)
    lat, c = M.clear_lateral(f, np.array([0.0, 0.0]), 5.0, walls, [], s)
    assert lat == 0.0 and c == pytest.approx(1.0)
    post = [np.array([4.0, -0.15])]
    lat, c = M.clear_lateral(f, np.array([0.0, 0.0]), 5.0, walls, post, s)
    assert c >= s.radius + s.margin and lat > 0           # to the side with room
    assert abs(lat) <= 0.5 * f.width - s.radius - s.margin + 1e-9


def test_walls_and_points_keeps_points_off_the_walls():
    wall = NS(kind=M.KIND_WALL, geometry=[0.0, 1.0, 10.0, 1.0], values=[1.0, math.pi / 2])
    on = NS(position=NS(x=3.0, y=1.02))
    off = NS(position=NS(x=3.0, y=0.3))
    walls, pts = M.walls_and_points([wall], [on, off])
    assert len(walls) == 1 and len(pts) == 1 and pts[0] == pytest.approx([3.0, 0.3])


def test_an_echo_that_stopped_a_leg_moves_the_next_one_clear():
    """A leg along a hall whose axis was found 10 cm south of the truth passed a post the world
    model had not mapped, and the base's sonar guard stopped it 0.15 m short (a crash-recovery run):
    the guard's echo, read back from its message into map, makes the replanned leg step north,
    clear of the post by the radius + margin."""
    from mobi_base.safety import guard_obstacle, parse_guard_text
    angles = [2 * math.pi * k / 12 for k in range(12)]
    X = np.array([8.47, -0.11, math.radians(-11.0)])           # where the robot stopped (map)
    post = np.array([9.0, -0.7])                               # the pillar (radius 0.12), not in the map
    k, free, d = parse_guard_text("obstructed: sonar_11 sees an obstacle 0.15 m ahead of the shell "
                                  "(direction 11 deg): speed cap 0.01 m/s")
    p = guard_obstacle(k, free, d, angles, 0.325)
    c, s = math.cos(X[2]), math.sin(X[2])
    q = X[:2] + np.array([c * p[0] - s * p[1], s * p[0] + c * p[1]])
    assert np.linalg.norm(q - post) < 0.12 + 0.1               # on the post's face, within 10 cm
    f = M.HallFrame("corridor_1", np.array([-0.76, -0.11]), np.array([1.0, 0.0]), 2.0, 20.0)
    ps = M.PathSettings()
    lat0, clr0 = M.clear_lateral(f, X, 10.78 + 0.76, [], [], ps)
    assert lat0 == 0.0                                         # nothing known: the axis
    lat, clr = M.clear_lateral(f, X, 10.78 + 0.76, [], [q], ps)
    assert lat > 0.0 and clr >= ps.radius + ps.margin, (lat, clr)
    assert M.clearance(X[:2], f.point(10.78 + 0.76, lat), [], [post]) > ps.radius + 0.12


def test_a_door_not_found_from_in_front_is_looked_at_from_past_it_else_before_it():
    f = M.HallFrame("h", np.array([0.0, 0.0]), np.array([1.0, 0.0]), 2.0, 16.0)
    assert M.look_aside_at(f, 11.2, +1.0, 1.0) == pytest.approx(12.2)     # past it, the way the robot went
    assert M.look_aside_at(f, 11.2, -1.0, 1.0) == pytest.approx(10.2)     # travelling the other way
    assert M.look_aside_at(f, 15.0, +1.0, 1.0) == pytest.approx(14.0)     # the hall ends: before it
    assert M.look_aside_at(f, 0.8, -1.0, 1.0) == pytest.approx(1.8)
    short = M.HallFrame("s", np.array([0.0, 0.0]), np.array([1.0, 0.0]), 2.0, 1.5)
    assert M.look_aside_at(short, 0.75, +1.0, 1.0) is None               # nowhere to look from
    assert M.look_aside_at(f, 11.2, +1.0, 0.0) is None                    # switched off
