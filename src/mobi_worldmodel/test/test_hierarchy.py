"""The hierarchical map from sensor features (mobi_worldmodel.hierarchy): walls, halls, doors and
their state, recognised from seeded sonar scans of the simulator's echo physics and stereo-like
edge points; the world file is read here only to make the sensor data and to score."""
from __future__ import annotations

import math

import numpy as np
import pytest

from mobi_common import se2
from mobi_common.description import load_robot
from mobi_sim.world import load_world
from mobi_sonar.evaluation import simulate_scan, world_path
from mobi_sonar.features import InterpretSettings, Ring, interpret
from mobi_worldmodel import hierarchy as H

ROBOT = load_robot()
RING = Ring.from_robot(ROBOT)
WORLD = load_world(world_path("default_hallway"))
START = np.array([1.0, 0.0, 0.0])          # map = the robot's start pose in the world


def stops_along(xs, seed: int, pose_sigma=(0.005, 0.005, math.radians(0.1)), steps: int = 6,
                world=WORLD, y: float = 0.0):
    """Scans at true poses (x, y, 0) of the world; each stop's pose in map is the truth plus a
    draw from its stated covariance (as the merged poses are)."""
    rng = np.random.default_rng(seed)
    C = np.diag(np.square(pose_sigma))
    out = []
    for k, x in enumerate(xs):
        true_w = np.array([x, y, 0.0])
        sim = simulate_scan(world, true_w, ROBOT, seed=1000 * seed + k, steps=steps)
        f = interpret(sim.data, RING, InterpretSettings())
        lines = [H.ScanLine(ln.rho, ln.alpha, ln.cov, ln.start, ln.end, ln.may_be_corner) for ln in f.lines]
        d = sim.data
        readings = [H.Reading(d.origin[i], float(d.bearing[i]), float(d.range[i])) for i in range(len(d.range))]
        true_m = se2.compose(se2.inverse(START), true_w)
        est = true_m + rng.multivariate_normal(np.zeros(3), C)
        # the scan was taken in the frame of the estimated pose: its lines are where the robot
        # thinks they are, so carry them with the error the estimate has
        out.append((H.Stop(pose=est, cov=C, lines=lines, readings=readings), true_m))
    return out


def test_line_to_map_matches_a_numeric_jacobian():
    rho, alpha = 1.3, 0.4
    C = np.array([[1e-4, 2e-5], [2e-5, 4e-4]])
    X = np.array([2.0, -1.0, 0.3])
    CX = np.diag([1e-4, 4e-4, 1e-5])
    r, a, Cm = H.line_to_map(rho, alpha, C, X, CX)
    # the line's points map onto the new line
    n = np.array([math.cos(alpha), math.sin(alpha)])
    for u in (-1.0, 0.5, 2.0):
        p = rho * n + u * np.array([-n[1], n[0]])
        q = se2.compose(X, np.array([p[0], p[1], 0.0]))[:2]
        assert q @ np.array([math.cos(a), math.sin(a)]) == pytest.approx(r, abs=1e-12)
    # first-order covariance against finite differences
    def f(v):
        rr, aa, _ = H.line_to_map(v[0], v[1], C, v[2:], CX)
        return np.array([rr, aa])
    v0 = np.array([rho, alpha, *X])
    J = np.column_stack([(f(v0 + h) - f(v0 - h)) / 2e-6 for h in np.eye(5) * 1e-6])
    P = np.zeros((5, 5))
    P[:2, :2], P[2:, 2:] = C, CX
    np.testing.assert_allclose(Cm, J @ P @ J.T, rtol=1e-6, atol=1e-12)


def test_walls_and_hall_of_the_default_hallway():
    data = stops_along([1.0, 3.5, 6.0, 8.5], seed=1)
    stops = [s for s, _ in data]
    walls = H.fuse_walls(stops)
    halls = H.find_halls(walls, [s.pose[:2] for s in stops])
    # the two long walls of corridor_1 (y = +-1 in the world, map = world shifted by the start)
    def y_at(w, x):                       # the wall's line at map x
        return (w.rho - x * math.cos(w.alpha)) / math.sin(w.alpha)
    xs = [s.pose[0] for s in stops]
    north = [w for w in walls if abs(w.alpha - math.pi / 2) < 0.05 and all(abs(y_at(w, x) - 1.0) < 0.03 for x in xs)]
    south = [w for w in walls if abs(w.alpha + math.pi / 2) < 0.05 and all(abs(y_at(w, x) + 1.0) < 0.03 for x in xs)]
    assert north and south, [(w.rho, math.degrees(w.alpha)) for w in walls]
    assert len(halls) == 1
    h = halls[0]
    assert abs(h.width - 2.0) < 0.02
    assert abs(math.degrees(h.direction)) < 0.5
    assert abs(h.offset) < 0.02
    assert np.all(np.linalg.eigvalsh(h.cov) > 0)
    # no post becomes a wall: pillar_a (world (10, -0.7)) is inside the hall
    for w in walls:
        a, b = w.ends
        assert not (min(abs(a[1]), abs(b[1])) < 0.85 and w.length < 1.0)


def test_fusion_does_not_depend_on_the_order_of_the_stops():
    stops = [s for s, _ in stops_along([1.0, 3.5, 6.0, 8.5], seed=2)]
    a = H.fuse_walls(stops)
    b = H.fuse_walls(stops[::-1])
    key = lambda ws: sorted((round(w.rho, 6), round(w.alpha, 6)) for w in ws)  # noqa: E731
    assert key(a) == key(b)


@pytest.mark.parametrize("seed", [3, 4])
def test_hall_estimate_is_consistent_over_seeds(seed):
    """NEES of (width, direction, offset) against the truth, over seeded runs of two stops each
    (the stated covariance includes a per-scan model error, so it may be conservative; it must
    not be overconfident)."""
    nees = []
    for s in range(seed * 10, seed * 10 + 8):
        stops = [st for st, _ in stops_along([2.0, 4.5], seed=s)]
        walls = H.fuse_walls(stops)
        halls = H.find_halls(walls, [st.pose[:2] for st in stops])
        if not halls:
            continue
        h = halls[0]
        e = np.array([h.width - 2.0, H.wrap(2 * h.direction) / 2, h.offset - 0.0])
        nees.append(float(e @ np.linalg.solve(h.cov, e)))
    assert len(nees) >= 6
    print(f"hall NEES over {len(nees)} runs: mean {np.mean(nees):.2f} (3 dof)")
    assert np.mean(nees) < 7.8          # chi2_3 95 % of a single draw: never overconfident on average


def _wall(rho, alpha, sr, sa, u=(0.0, 1.5), wid=1):
    return H.Wall(id=wid, rho=rho, alpha=alpha, cov=np.diag([sr ** 2, sa ** 2]), u=u, stops={0, 1})


def test_points_on_a_wall_refine_its_line_consistently_and_a_recess_edge_is_left_out():
    """A wall the sonar saw over 1.5 m (y = 1 in map, normal +y), two corners on its face 5 m
    apart and a door's recess edge 7 cm behind it: the corners tighten the line (covariance
    intersection with the sonar's, as both went through the same poses), the recess edge is
    left out (in all but 2 % of the draws). Over 300 seeded draws the refined (rho, alpha) is
    better, and not overconfident where the recess edge was left out."""
    rng = np.random.default_rng(11)
    sr, sa, sp = 0.01, math.radians(0.6), 0.01
    truth = np.array([1.0, math.pi / 2])
    corners = [np.array([-1.0, 1.0]), np.array([4.0, 1.0])]
    recess = np.array([2.0, 1.07])
    e0, e1, nees, tight, recess_used = [], [], [], 0, 0
    for _ in range(300):
        prior = truth + rng.normal(0.0, [sr, sa])
        w = _wall(prior[0], prior[1], sr, sa)
        pts = {k: (p + rng.normal(0.0, sp, 2), np.eye(2) * sp ** 2) for k, p in enumerate(corners)}
        pts[7] = (recess + rng.normal(0.0, sp, 2), np.eye(2) * sp ** 2)
        (r,) = H.points_on_walls([w], pts)
        # was the recess edge used? (the line differs from the one without it)
        (r2,) = H.points_on_walls([w], {k: v for k, v in pts.items() if k != 7})
        used = (r.rho, r.alpha) != (r2.rho, r2.alpha)
        recess_used += used
        assert r.cov[1, 1] <= w.cov[1, 1] and r.u == w.u and r.id == w.id
        tight += r.cov[1, 1] < 0.5 * w.cov[1, 1]
        e = np.array([r.rho - truth[0], H.wrap(r.alpha - truth[1])])
        e0.append(abs(prior[1] - truth[1]))
        e1.append(abs(e[1]))
        nees.append((float(e @ np.linalg.solve(r.cov, e)), used))
    # the far corner is 4 m beyond what the sonar saw: a sonar line 2.5 sigma off in direction
    # misses it by more than the face's tolerance, and one corner alone adds nothing to the
    # intersection (4 % of the draws)
    assert tight >= 0.9 * 300, tight
    # a sonar line 1-1.5 sigma off in direction that passes within the tolerance of the recess
    # edge and the near corner, and misses the far corner, is as the points say: 2 % of the draws
    assert recess_used <= 0.05 * 300, recess_used
    assert np.sqrt(np.mean(np.square(e1))) < 0.75 * np.sqrt(np.mean(np.square(e0)))   # 0.66 measured
    print(f"wall refined by two corners ({tight} of 300 with both, the recess edge in {recess_used}): alpha rms {math.degrees(np.sqrt(np.mean(np.square(e0)))):.3f} -> "
          f"{math.degrees(np.sqrt(np.mean(np.square(e1)))):.3f} deg; NEES mean {np.mean([n for n, _ in nees]):.2f}, "
          f"{np.mean([n for n, u in nees if not u]):.2f} without the recess edge (2 dof)")
    # chi2_2 mean 2: not overconfident where the points were the face's (the intersection is
    # conservative); a recess edge taken for the face is (NEES 13-50 in those 2 %)
    assert np.mean([n for n, u in nees if not u]) < 2.0 * 1.15
    # points that are excluded (a door's jamb faces, already a piece of the wall) are not used
    (r3,) = H.points_on_walls([w], pts, exclude=frozenset({0, 1, 7}))
    assert (r3.rho, r3.alpha) == (w.rho, w.alpha)
    # off: the wall as the sonar gave it
    (r4,) = H.points_on_walls([w], pts, H.HierarchySettings(wall_points=False))
    assert (r4.rho, r4.alpha) == (w.rho, w.alpha)


def test_a_halls_direction_leans_on_its_better_known_wall():
    """Two walls 2 m apart, the south one well known and true, the north one 1 deg off with a
    5x larger sigma: the hall's direction is their information-weighted mean, not the bisector."""
    south = _wall(1.0, -math.pi / 2, 0.005, math.radians(0.2), u=(-3.0, 3.0), wid=1)
    north = _wall(1.0, math.pi / 2 + math.radians(1.0), 0.005, math.radians(1.0), u=(-3.0, 3.0), wid=2)
    (h,) = H.find_halls([south, north], [np.zeros(2)])
    w_n = 0.2 ** 2 / (0.2 ** 2 + 1.0 ** 2)
    assert math.degrees(h.direction) == pytest.approx(w_n * 1.0, abs=1e-6)
    assert abs(h.width - 2.0) < 0.01 and abs(h.offset) < 0.01
    # its stated direction sigma is about that of the weighted mean
    sd = math.degrees(math.sqrt(h.cov[1, 1]))
    assert sd == pytest.approx(math.sqrt(1.0 / (1 / 0.2 ** 2 + 1 / 1.0 ** 2)), rel=0.05)


def _door_points(world, ids, rng, sigma=0.008):
    """Map points of the doors' vertical edges (jamb corners) as stereo would give them."""
    pts = {}
    k = 0
    for v, owner in zip(world.verticals, world.vertical_owner):
        if any(owner.startswith(i + ".") or f"+{i}." in owner or owner.endswith(i) for i in ids) or \
                any(i in owner for i in ids):
            p = se2.compose(se2.inverse(START), np.array([v[0], v[1], 0.0]))[:2]
            pts[k] = (p + rng.normal(0.0, sigma, 2), np.eye(2) * sigma ** 2)
            k += 1
    return pts


def test_doors_found_centred_and_their_state_sensed():
    rng = np.random.default_rng(5)
    data = stops_along([1.0, 3.5, 6.0, 8.5, 11.0, 12.0], seed=5)
    stops = [s for s, _ in data]
    # the open door_105 (12, 1) has only its gap's ends as edges; the closed door_106 (12.5, -1)
    # also its recess corners
    pts = _door_points(WORLD, ["door_105", "door_106"], rng)
    gap105 = next(d for d in WORLD.doors if d["id"] == "door_105")["gap"]
    for p in gap105:                      # the open gap's ends (wall corners, owned by the wall)
        q = se2.compose(se2.inverse(START), np.array([p[0], p[1], 0.0]))[:2]
        pts[len(pts)] = (q + rng.normal(0.0, 0.008, 2), np.eye(2) * 0.008 ** 2)
    h = H.build(stops, pts)
    found = {}
    for d in h.doors:
        world_c = se2.compose(START, np.array([*d.centre, 0.0]))[:2]
        found[tuple(np.round(world_c, 1))] = d
    d105 = min(h.doors, key=lambda d: np.linalg.norm(se2.compose(START, np.array([*d.centre, 0.0]))[:2] - [12.0, 1.0]))
    d106 = min(h.doors, key=lambda d: np.linalg.norm(se2.compose(START, np.array([*d.centre, 0.0]))[:2] - [12.5, -1.0]))
    c105 = se2.compose(START, np.array([*d105.centre, 0.0]))[:2]
    c106 = se2.compose(START, np.array([*d106.centre, 0.0]))[:2]
    assert np.linalg.norm(c105 - [12.0, 1.0]) < 0.05, c105
    assert np.linalg.norm(c106 - [12.5, -1.0]) < 0.05, c106
    assert abs(d105.width - 0.9) < 0.05 and abs(d106.width - 0.9) < 0.05
    # the stop at x = 12 is in front of door_105; door_106's centre is 0.5 m off its axis there
    assert d105.state == H.OPEN, d105.votes
    assert d106.state in (H.CLOSED, H.UNKNOWN), d106.votes
    assert np.all(np.linalg.eigvalsh(d105.values_cov) > 0)


def test_a_closed_door_in_front_of_the_robot_is_sensed_closed():
    rng = np.random.default_rng(6)
    stops = [s for s, _ in stops_along([11.0, 12.5, 14.0], seed=6)]
    pts = _door_points(WORLD, ["door_106"], rng)
    h = H.build(stops, pts)
    d = min(h.doors, key=lambda d: np.linalg.norm(se2.compose(START, np.array([*d.centre, 0.0]))[:2] - [12.5, -1.0]))
    assert d.state == H.CLOSED, d.votes
    assert d.votes[1] >= 2 and d.votes[0] == 0


def test_names_come_from_the_plan_where_the_geometry_agrees():
    stops = [s for s, _ in stops_along([1.0, 3.5, 6.0], seed=7)]
    rng = np.random.default_rng(7)
    pts = _door_points(WORLD, ["door_101", "door_102"], rng)
    # the plan's hall is off by 15 cm and 1.5 deg, its doors 20 cm along: still joined
    ph = [H.PlanHall("corridor_1", np.array([-1.0, 0.15]), np.array([19.0, 0.15 + 20 * math.tan(math.radians(1.5))]), 2.0),
          H.PlanHall("corridor_2", np.array([20.0, -1.0]), np.array([20.0, 12.0]), 2.0)]
    pd = [H.PlanDoor("door_101", "corridor_1", 4.2, "left", 0.9), H.PlanDoor("door_102", "corridor_1", 3.3, "right", 0.9),
          H.PlanDoor("door_103", "corridor_1", 8.0, "left", 0.9)]
    h = H.build(stops, pts, plan_halls=ph, plan_doors=pd, building="stanford_building")
    assert [x.name for x in h.halls] == ["corridor_1"]
    names = sorted(d.name for d in h.doors)
    assert names == ["door_101", "door_102"], names
    # a plan whose hall runs across the found one joins nothing
    h2 = H.build(stops, pts, plan_halls=[H.PlanHall("corridor_9", np.array([5.0, -5.0]), np.array([5.0, 5.0]), 2.0)],
                 plan_doors=[])
    assert all(not x.name for x in h2.halls)


def _piece(stop_xy, y_wall, x_mid, sigma_rho, sigma_alpha=math.radians(1.5), length=0.14, corner=False):
    """A sonar line of a stop at (x, y, 0) of map: the wall y = y_wall seen around x_mid."""
    sx, sy = stop_xy
    sgn = 1.0 if y_wall > sy else -1.0
    rho = abs(y_wall - sy)
    C = np.diag([sigma_rho ** 2, sigma_alpha ** 2])
    p0 = np.array([x_mid - sx - length / 2, y_wall - sy])
    p1 = np.array([x_mid - sx + length / 2, y_wall - sy])
    return H.ScanLine(rho, sgn * math.pi / 2, C, p0, p1, corner)


def test_a_closed_doors_recessed_panel_is_not_its_wall_and_the_door_face_is():
    """A 2 m hall (y = -1..1 of map) with a closed door in its north wall at x = 1.05..1.95,
    its panel recessed 7 cm. The north wall's sonar: a face piece at x = 0 that may be a corner
    (so it is no wall alone), the panel seen from the stop in front of the door, and one far
    piece at x = 4. Fused, the panel moves the wall by its recess and the hall is 3-4 cm too wide
    (the two_doors lab missions before the door faces were used); with the door's jamb faces as a
    piece of the wall and the panel left out, the width is right."""
    C_pose = np.diag([0.005 ** 2, 0.005 ** 2, math.radians(0.3) ** 2])
    s0 = H.Stop(pose=np.array([0.0, 0.0, 0.0]), cov=C_pose, lines=[
        _piece((0, 0), -1.0, 0.0, 0.004), _piece((0, 0), 1.0, 0.0, 0.004, corner=True)])
    s1 = H.Stop(pose=np.array([1.5, 0.0, 0.0]), cov=C_pose, lines=[
        _piece((1.5, 0), -1.0, 1.5, 0.004), _piece((1.5, 0), 1.07, 1.5, 0.03)])
    s2 = H.Stop(pose=np.array([4.0, 0.0, 0.0]), cov=C_pose, lines=[
        _piece((4.0, 0), -1.0, 4.0, 0.004), _piece((4.0, 0), 1.0, 4.0, 0.12)])
    rng = np.random.default_rng(11)
    sig = 0.008
    edges = [(1.05, 1.0), (1.05, 1.07), (1.95, 1.0), (1.95, 1.07)]    # jamb faces and recess corners
    pts = {k: (np.array(p) + rng.normal(0.0, sig, 2), np.eye(2) * sig ** 2) for k, p in enumerate(edges)}
    stops = [s0, s1, s2]
    import dataclasses
    before = H.build(stops, pts, dataclasses.replace(H.HierarchySettings(), door_faces=False, wall_points=False))
    after = H.build(stops, pts)
    assert len(before.halls) == 1 and before.halls[0].width - 2.0 > 0.02, [h.width for h in before.halls]
    # the jamb faces as points on the wall do the same without the door's face piece
    points_only = H.build(stops, pts, dataclasses.replace(H.HierarchySettings(), door_faces=False))
    assert len(points_only.halls) == 1 and abs(points_only.halls[0].width - 2.0) < 0.015, points_only.halls[0].width
    assert len(after.halls) == 1
    h = after.halls[0]
    assert abs(h.width - 2.0) < 0.015, h.width
    assert abs(math.degrees(h.direction)) < 0.5
    north = next(w for w in after.walls if w.id in h.parts and w.alpha > 0)
    assert north.rho == pytest.approx(1.0, abs=0.015)
    # the panel piece is what was left out, and the door is found on the face
    panels = H.door_panels(after.doors, H._scan_pieces(stops, H.HierarchySettings()))
    assert panels == {(1, 1)}
    d = next(x for x in after.doors if abs(x.centre[0] - 1.5) < 0.1)
    assert d.centre[1] == pytest.approx(1.0, abs=0.015) and d.faces is not None


def test_a_door_alone_makes_its_wall_and_with_the_opposite_wall_a_hall():
    """A branch whose west wall the sonar never saw (a corner at its foot and an open door along
    it): the open door's jamb faces at x = 0 of map, y = 2.05..2.95, are that wall, and with the
    east wall (x = 2) the branch is found, 2 m wide, running along y."""
    C_pose = np.diag([0.005 ** 2, 0.005 ** 2, math.radians(0.3) ** 2])

    def east(stop_y, y_mid):             # the wall x = 2 seen from (1, stop_y), heading 0
        C = np.diag([0.004 ** 2, math.radians(1.0) ** 2])
        p0, p1 = np.array([1.0, y_mid - stop_y - 0.07]), np.array([1.0, y_mid - stop_y + 0.07])
        return H.ScanLine(1.0, 0.0, C, p0, p1, False)
    stops = [H.Stop(pose=np.array([1.0, 1.0, 0.0]), cov=C_pose, lines=[east(1.0, 1.0)]),
             H.Stop(pose=np.array([1.0, 3.0, 0.0]), cov=C_pose, lines=[east(3.0, 3.0)])]
    rng = np.random.default_rng(12)
    sig = 0.008
    edges = [(0.0, 2.05), (-0.07, 2.05), (0.0, 2.95), (-0.07, 2.95)]
    pts = {k: (np.array(p) + rng.normal(0.0, sig, 2), np.eye(2) * sig ** 2) for k, p in enumerate(edges)}
    # the plan's sketch of the branch (10 cm and 1 deg off) is where the door is looked for
    ph = [H.PlanHall("branch", np.array([1.1, -0.5]), np.array([1.1 + 6.5 * math.tan(math.radians(1.0)), 6.0]), 2.0)]
    import dataclasses
    assert not H.build(stops, pts, dataclasses.replace(H.HierarchySettings(), door_faces=False), plan_halls=ph).halls
    h = H.build(stops, pts, plan_halls=ph)
    assert len(h.halls) == 1, [(w.rho, math.degrees(w.alpha)) for w in h.walls]
    assert h.halls[0].name == "branch"
    hall = h.halls[0]
    assert abs(hall.width - 2.0) < 0.02
    assert abs(abs(math.degrees(hall.direction)) - 90.0) < 1.5
    assert len(h.doors) == 1 and abs(h.doors[0].width - 0.9) < 0.03


def test_a_wall_seen_from_stops_far_from_map_takes_its_direction_from_where_they_saw_it():
    """A smooth wall y = 1 seen from two stops 1.5 m apart, 6 m from map's origin: each scan's line
    is at the foot of its normal, its offset good to 3 mm and its direction to 1.5 deg only (the
    bearing prior). The wall's direction must come from where the two pieces lie, as well far from
    the origin as near it (the per-line model error turns a line about what was seen of it, not
    about map's origin): its mean error is the pieces' offsets over their spacing, well under a
    single scan's, and its stated covariance is not overconfident."""
    rng = np.random.default_rng(5)
    C_pose = np.diag([1e-6, 1e-6, 1e-8])
    s = H.HierarchySettings()
    errs, nees = [], []
    for _ in range(200):
        stops = []
        for x in (6.0, 7.5):
            a = math.pi / 2 + rng.normal(0.0, math.radians(1.5))
            rho = 1.0 + rng.normal(0.0, 0.003)
            C = np.diag([0.003 ** 2, math.radians(1.5) ** 2])
            p0, p1 = np.array([-0.07, 1.0]), np.array([0.07, 1.0])
            stops.append(H.Stop(pose=np.array([x, 0.0, 0.0]), cov=C_pose, lines=[H.ScanLine(rho, a, C, p0, p1, False)]))
        walls = H.fuse_walls(stops, s)
        assert len(walls) == 1 and walls[0].stops == {0, 1}
        w = walls[0]
        e = np.array([w.rho - 1.0, H.wrap(w.alpha - math.pi / 2)])
        errs.append(abs(e[1]))
        nees.append(float(e @ np.linalg.solve(w.cov, e)))
    mean_err = math.degrees(float(np.mean(errs)))
    print(f"direction error mean {mean_err:.3f} deg (one scan: {math.degrees(math.radians(1.5) * math.sqrt(2 / math.pi)):.2f}), "
          f"NEES mean {np.mean(nees):.2f}")
    assert mean_err < 0.4
    assert np.mean(nees) < 2.5              # 2 dof; the model error makes it conservative


def _door(x, y_face, normal_y, width=0.9, points=()):
    n = np.array([0.0, normal_y])
    return H.Door(id=0, wall=1, centre=np.array([x, y_face]), cov=np.eye(2) * 1e-4, width=width,
                  jambs=(np.array([x - width / 2, y_face]), np.array([x + width / 2, y_face])), points=list(points),
                  normal=n, tangent=np.array([-n[1], n[0]]))


def test_two_doors_at_one_place_along_a_wall_are_one_door_with_the_front_edges_as_its_face():
    """A door's recess edges found as a door of their own (on a line through the recessed panel)
    beside the door its front edges make: one door, the front one, with all four edges."""
    front = _door(1.5, 1.0, 1.0, points=[0, 1])
    recess = _door(1.502, 1.075, 1.0, width=0.88, points=[2, 3])
    beside = _door(2.6, 1.0, 1.0, points=[4, 5])           # the next door along: another door
    across = _door(1.5, -1.0, -1.0, points=[6, 7])         # the hall's other side: another door
    out = H.one_door_per_place([recess, front, beside, across])
    assert [d.points for d in out] == [[0, 1, 2, 3], [4, 5], [6, 7]]
    assert out[0] is front
    # the robot is south of a south wall's doors too: front-most is along the door's own normal
    a, b = _door(4.0, -1.09, -1.0, points=[0]), _door(4.0, -1.26, -1.0, points=[1])
    assert H.one_door_per_place([b, a]) == [a]


def _mission_snapshot(name: str, world_name: str):
    """The stops (sonar at their merged poses), the map's points, the plan's halls and doors in
    map and the truth of a world model snapshot in test/data written by a mission."""
    import json
    from pathlib import Path
    from mobi_planner.plan import load_plan
    from mobi_worldmodel.fig11 import Fig11Settings
    from mobi_worldmodel.hierarchy_eval import truth_hierarchy
    from mobi_worldmodel.online import WorldModelCore
    from mobi_worldmodel.worldmodel_node import plan_in_map
    d = json.loads((Path(__file__).parent / "data" / name).read_text())
    core, names, _ = WorldModelCore.from_json(d, Fig11Settings(max_range=6.0, coarse_gate_scale=25.0))
    est = core.estimate()
    stops = []
    for k, frame in enumerate(names):
        st = d["sonar_stops"].get(frame)
        if st is not None:
            stops.append(H.Stop(pose=est.poses[k], cov=est.pose_covs[k],
                                lines=[H.ScanLine(float(r), float(a), np.asarray(c), np.asarray(p0), np.asarray(p1), bool(mc))
                                       for r, a, c, p0, p1, mc in st["lines"]],
                                readings=[H.Reading(np.asarray(o), float(b), float(rg)) for o, b, rg in st["readings"]]))
    points = {int(t): (np.asarray(p), np.asarray(C)) for t, (p, C) in est.points.items()}
    here = Path(__file__).resolve().parents[2]
    ph, pd = plan_in_map(load_plan(here / "mobi_planner" / "plans" / f"{world_name}.yaml"))
    world = load_world(world_path(world_name))
    return stops, points, ph, pd, truth_hierarchy(world, np.asarray(world.robot_start, float))


def test_a_closed_door_found_twice_in_a_mission_is_one_and_the_hall_keeps_its_width():
    """The snapshot the world model wrote in a two_doors office_s mission (seed 5; test/data): the
    closed door_lab_hall's front edges were found as a door on the north wall (face y = 1.003 of
    map), and its recess edges as a second door on a line 7.5 cm behind, which the sonar had fused
    from the door's panel and the north wall 5 m further east (tilted 0.65 deg). The hall came out
    3.37 cm too wide and the door was counted twice. As one door with its front edges as the
    face, its panel leaves the wall and the hall is 2 m wide."""
    stops, points, ph, pd, truth = _mission_snapshot("office_s_closed_door_twice.json", "two_doors")
    true_hall = next(t for t in truth["halls"] if t["id"] == "main_hall")
    true_door = next(t for t in truth["doors"] if t["id"] == "door_lab_hall")
    h = H.build(stops, points, H.HierarchySettings(), ph, pd)
    near = [x for x in h.doors if np.linalg.norm(x.centre - true_door["centre"]) < 0.3]
    assert len(near) == 1, [x.centre for x in near]
    assert near[0].name == "door_lab_hall" and near[0].state == H.CLOSED
    assert np.linalg.norm(near[0].centre - true_door["centre"]) < 0.02, near[0].centre
    hall = next(x for x in h.halls if x.name == "main_hall")
    assert abs(hall.width - true_hall["width"]) < 0.01, hall.width


def test_a_short_branch_takes_its_direction_from_the_corners_on_its_walls():
    """The snapshot of a two_doors lab mission (seed 8 of the seventeenth session; test/data): the
    sonar saw the branch's walls at normal incidence from two stops 1.15 m apart, so each wall's
    direction was known to 0.7-0.8 deg, and the branch came out 0.51 deg off (the issue's bound is
    0.5 deg). The corners at the branch's mouth and at its far end, 6 m apart, were in the map to
    1-4 cm: on the walls' faces, with the direction weighted by what each wall knows, the branch
    is 0.26 deg off; its stated sigma still covers the error."""
    import dataclasses
    stops, points, ph, pd, truth = _mission_snapshot("lab_branch_tilted.json", "two_doors")
    true_branch = next(t for t in truth["halls"] if t["id"] == "branch")

    def branch(settings):
        h = H.build(stops, points, settings, ph, pd)
        b = next(x for x in h.halls if x.name == "branch")
        err = math.degrees(H.wrap(2 * (b.direction - true_branch["direction"])) / 2)
        return b, err, h
    b0, e0, _ = branch(dataclasses.replace(H.HierarchySettings(), wall_points=False))
    b1, e1, h = branch(H.HierarchySettings())
    print(f"branch direction error {e0:+.3f} -> {e1:+.3f} deg (sigma {math.degrees(math.sqrt(b0.cov[1, 1])):.3f} -> "
          f"{math.degrees(math.sqrt(b1.cov[1, 1])):.3f})")
    assert abs(e0) > 0.5                     # the sonar's walls alone (and the weighted direction)
    assert abs(e1) < 0.35
    assert abs(e1) < 2.0 * math.degrees(math.sqrt(b1.cov[1, 1]))
    assert abs(b1.width - true_branch["width"]) < 0.01
    # every door as before: the points on walls do not move them
    assert sorted(d.name for d in h.doors) == ["door_lab_branch", "door_lab_hall", "door_office_s"]
    for d in h.doors:
        t = next(x for x in truth["doors"] if x["id"] == d.name)
        assert np.linalg.norm(d.centre - t["centre"]) < 0.05, (d.name, d.centre)
