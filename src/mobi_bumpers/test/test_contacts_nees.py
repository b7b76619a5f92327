"""Interpreted contacts against the simulator's truth (mobi_sim.bumper_model, offline), over seeded
bumps in the default hallway and two worlds built here (round posts of 3-20 cm radius and a square
column; a doorway with open and recessed doors).

A bump: an obstacle point p (on a wall, a post, a wall end / door edge / square-post corner), an
approach direction u, a lateral offset and a heading; the robot starts clear at p + u (R + 2 cm)
and is pushed along -u until the body's penetration (mobi_sim.omni_body.penetration, the sim's
collision measure) reaches a target drawn uniformly in [0, depth]: the robot comes to rest
anywhere between touching and a fully compressed shell. A bump with nothing pressed is not one.

Truth per contact (the sim labels the deepest obstacle point of each pressed bumper, in map,
taken into base_link with the pose): single, its bumper's point; planar, the central bumper's;
corner, of the two bumpers' points the one nearer the interpreted vertex (the other can be the
same object's deepest point elsewhere on its bumper: a post or a wall end lying along it).
"""
import math
from collections import Counter, defaultdict

import numpy as np
import pytest
from scipy.stats import chi2

from mobi_bumpers.contacts import KIND_CORNER, KIND_PLANAR, KIND_SINGLE, BumperGeometry, interpret
from mobi_common.description import bumper_polygon, load_robot
from mobi_sim.bumper_model import BumperModel, BumperRing
from mobi_sim.omni_body import penetration
from mobi_sim.world import load_world, parse_world

ROBOT = load_robot()
GEOM = BumperGeometry.from_robot(ROBOT)
RING = BumperRing.from_robot(ROBOT)
POLY = bumper_polygon(ROBOT)
REACH = float(np.hypot(*POLY.T).max())
N_PER_SCENARIO = 80


def unit(a):
    return np.array([math.cos(a), math.sin(a)])


def wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def to_body(pose, p):
    c, s = math.cos(pose[2]), math.sin(pose[2])
    q = np.asarray(p, float) - pose[:2]
    return np.array([c * q[0] + s * q[1], -s * q[0] + c * q[1]])


MATS = {"plaster": {"grey": 170, "specular": True}, "wood": {"grey": 95, "specular": True},
        "brick": {"grey": 120, "specular": False}}


def posts_world():
    """A 10 x 6 m room with round posts of radius 3, 6, 12, 20 cm and a 30 cm square column."""
    return parse_world({
        "format": "mobi_world/1", "name": "posts", "materials": MATS,
        "walls": [{"id": "box", "points": [[0, 0], [10, 0], [10, 6], [0, 6], [0, 0]], "material": "plaster"}],
        "posts": [{"id": f"post_{int(r * 100)}cm", "center": [1.5 + 1.7 * i, 3.0], "radius": r, "material": "brick"}
                  for i, r in enumerate([0.03, 0.06, 0.12, 0.2])]
        + [{"id": "column", "center": [8.5, 3.0], "size": [0.3, 0.3], "yaw": 0.4, "material": "brick"}],
        "halls": [{"id": "room", "polygon": [[0, 0], [10, 0], [10, 6], [0, 6]]}],
        "robot_start": [0.5, 0.5, 0.0]}, "posts")


def doorway_world():
    """A wall with two open doorways (the paper's doorway passing) and a door recessed by 12 cm."""
    return parse_world({
        "format": "mobi_world/1", "name": "doorways", "materials": MATS,
        "walls": [{"id": "w", "points": [[0, 0], [12, 0]], "material": "plaster"}],
        "doors": [{"id": "door_a", "wall": "w", "center": 3.0, "width": 0.9, "recess": 0.07, "recess_side": "left",
                   "state": "open", "material": "wood", "leads_to": "room"},
                  {"id": "door_b", "wall": "w", "center": 6.0, "width": 0.8, "recess": 0.0, "recess_side": "left",
                   "state": "open", "material": "wood", "leads_to": "room"},
                  {"id": "door_c", "wall": "w", "center": 9.0, "width": 0.9, "recess": 0.12, "recess_side": "left",
                   "state": "closed", "material": "wood", "leads_to": "room"}],
        "rooms": [{"id": "room", "polygon": [[0, 0], [12, 0], [12, 4], [0, 4]]}],
        "halls": [{"id": "hall", "polygon": [[0, -3], [12, -3], [12, 0], [0, 0]]}],
        "robot_start": [1.0, -1.5, 0.0]}, "doorways")


def push(world, p, u, lat, yaw, target):
    """Pose (3,) of a robot pushed along -u at p + lat (u turned +90 deg) until the body's
    penetration reaches ``target`` [m]; None when it starts in contact or meets nothing."""
    c0 = p + lat * np.array([-u[1], u[0]]) + u * (REACH + 0.02)

    def pen(lam):
        return penetration(world, POLY, np.array([*(c0 - lam * u), yaw]))[0]
    if pen(0.0) > 0:
        return None
    lam, step = 0.0, 0.003
    while pen(lam) < target:
        lam += step
        if lam > 0.8:
            return None
    lo, hi = lam - step, lam
    for _ in range(30):                      # bisection to 3e-12 m
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if pen(mid) < target else (lo, mid)
    return np.array([*(c0 - lo * u), yaw])


def free_normal(world, p, n):
    for sign in (1.0, -1.0):
        if world.region_of(p + 0.4 * sign * n) is not None:
            return sign * n
    return None


def scenario(world, kind, rng):
    """One bump of ``kind`` (wall, face_on, post, edge) in ``world``: pose or None."""
    S = world.segments
    if kind in ("wall", "face_on"):           # a point on a face longer than 1 m, from its free side
        L = np.hypot(S[:, 2] - S[:, 0], S[:, 3] - S[:, 1])
        i = int(rng.choice(np.nonzero(L > 1.0)[0]))
        a, b = S[i, :2], S[i, 2:]
        p = a + rng.uniform(0.4, L[i] - 0.4) * (b - a) / L[i]
        n = free_normal(world, p, world.seg_normal[i])
        if n is None:
            return None
        base = math.atan2(n[1], n[0])
        lat = rng.uniform(-0.2, 0.2)
        if kind == "wall":                    # any approach within 57 deg of the normal, any heading
            u, yaw = unit(base + rng.uniform(-1.0, 1.0)), rng.uniform(-math.pi, math.pi)
        else:                                 # straight at it with bumper k ahead, heading off by <= 3 deg
            k = int(rng.integers(12))
            u, yaw = n, wrap(base + math.pi - GEOM.normal_angle(k) + math.radians(rng.uniform(-3, 3)))
    elif kind == "post":
        cx, cy, r = world.posts[int(rng.integers(len(world.posts)))]
        a = rng.uniform(-math.pi, math.pi)
        p, u, yaw, lat = np.array([cx, cy]) + r * unit(a), unit(a), rng.uniform(-math.pi, math.pi), 0.0
    else:                                     # a convex vertical edge: wall end, door edge, column corner
        p = world.convex[int(rng.integers(len(world.convex)))]
        u, yaw, lat = unit(rng.uniform(-math.pi, math.pi)), rng.uniform(-math.pi, math.pi), 0.0
    return push(world, p, u, lat, yaw, rng.uniform(0.0, GEOM.depth))


def nees(c, q):
    e = q - c.mean
    return float(e @ np.linalg.solve(c.cov, e))


def wall_direction(world, pose, owner, q):
    """Direction [rad, base_link] from the robot to the face of ``owner`` through map point q,
    that face's length [m] and q's distance to the nearer end of the face [m]."""
    S = world.segments
    best = None
    for i in (i for i, o in enumerate(world.seg_owner) if o == owner):
        a, w = S[i, :2], S[i, 2:] - S[i, :2]
        lam = np.clip((q - a) @ w / (w @ w), 0.0, 1.0)
        dist = float(np.hypot(*(a + lam * w - q)))
        if best is None or dist < best[0]:
            best = (dist, i)
    i = best[1]
    a, b = S[i, :2], S[i, 2:]
    w = (b - a) / np.hypot(*(b - a))
    foot = a + ((pose[:2] - a) @ w) * w
    d = foot - pose[:2]
    end = min(float(np.hypot(*(q - a))), float(np.hypot(*(q - b))))
    return wrap(math.atan2(d[1], d[0]) - pose[2]), float(np.hypot(*(b - a))), end


def collect(world, kind, n, seed):
    """``n`` seeded bumps: per contact (kind, NEES, obstacle owner, normal z or None, scenario)."""
    model = BumperModel.from_world(RING, world)
    rng = np.random.default_rng(seed)
    rows, ambiguous, bumps = [], 0, 0
    for _ in range(30 * n):
        if bumps == n:
            break
        pose = scenario(world, kind, rng)
        if pose is None:
            continue
        res = model.press(pose)
        if not res.pressed.any():
            continue
        bumps += 1
        it = interpret(res.pressed, GEOM)
        ambiguous += bool(it.ambiguous)
        for c in it.contacts:
            ks = [c.bumpers[1]] if c.kind == KIND_PLANAR else list(c.bumpers)
            q = [to_body(pose, res.point[k]) for k in ks]
            j = int(np.argmin([np.hypot(*(qq - c.mean)) for qq in q]))
            k = ks[j]
            z = None
            if c.kind != KIND_SINGLE and len({res.owner[b] for b in c.bumpers}) == 1 and res.owner[k] in world.seg_owner:
                ang, length, end = wall_direction(world, pose, res.owner[k], res.point[k])
                if length > 1.0 and end > 0.05:   # a wall's face, not its end, a jamb or a column side
                    z = wrap(c.normal - ang) / c.normal_sigma
            rows.append((c.kind, nees(c, q[j]), res.owner[k], z, kind))
    assert bumps == n, f"{kind}: only {bumps} bumps"
    return rows, ambiguous


@pytest.fixture(scope="module")
def bumps():
    hall, posts, doors = load_world(), posts_world(), doorway_world()
    plan = [(hall, "wall", 1), (hall, "face_on", 2), (posts, "post", 3), (hall, "edge", 4), (doors, "edge", 5),
            (posts, "edge", 6), (doors, "face_on", 7), (doors, "wall", 8), (posts, "wall", 9)]
    rows, amb = [], 0
    for world, kind, seed in plan:
        r, a = collect(world, kind, N_PER_SCENARIO, seed)
        rows += r
        amb += a
    return rows, amb, len(plan) * N_PER_SCENARIO


def band(n, dof=2):
    """95 % band of the mean of n NEES samples of ``dof`` degrees of freedom."""
    return chi2.ppf(0.025, dof * n) / n, chi2.ppf(0.975, dof * n) / n


def test_kinds_appear_as_in_fig5(bumps):
    rows, amb, n = bumps
    by = Counter((r[4], r[0]) for r in rows)
    print("\ncontacts per (scenario, kind):", dict(sorted(by.items())), "bumps", n, "with ambiguous bumpers", amb)
    # Fig 5b: posts and door edges on a face -> one bumper
    assert by["post", KIND_SINGLE] >= 30 and by["edge", KIND_SINGLE] >= 60
    # Fig 5a: a wall met at a vertex -> the two bumpers meeting there
    assert by["wall", KIND_CORNER] >= 40
    # Fig 5c: a wall face-on -> three
    assert by["face_on", KIND_PLANAR] >= 80
    assert by["face_on", KIND_PLANAR] > 2 * (by["face_on", KIND_CORNER] + by["face_on", KIND_SINGLE])
    owners = {r[2] for r in rows if r[0] == KIND_SINGLE}
    assert {"post_3cm", "post_20cm", "pillar_a"} & owners and any(o.startswith("door_") for o in owners)
    assert amb <= 0.05 * n


def test_contact_nees_is_inside_the_95_percent_band(bumps):
    rows, _, _ = bumps
    e = np.array([r[1] for r in rows])
    lo, hi = band(len(e))
    print(f"\nall: N={len(e)} mean NEES {e.mean():.3f} band [{lo:.3f}, {hi:.3f}]")
    for kind in (KIND_SINGLE, KIND_CORNER, KIND_PLANAR):
        k = np.array([r[1] for r in rows if r[0] == kind])
        print(f"kind {kind}: N={len(k)} mean {k.mean():.3f} median {np.median(k):.3f} max {k.max():.2f} band {band(len(k))}")
    assert len(e) >= 50
    assert lo <= e.mean() <= hi
    # no kind is badly off on its own (each within 30 % of 2)
    for kind in (KIND_SINGLE, KIND_CORNER, KIND_PLANAR):
        k = np.array([r[1] for r in rows if r[0] == kind])
        assert 1.4 <= k.mean() <= 2.6, (kind, k.mean())


def test_wall_normals_are_consistent_with_normal_sigma(bumps):
    rows, _, _ = bumps
    z = defaultdict(list)
    for kind, _, _, zz, scen in rows:
        if zz is not None:
            z[kind, scen].append(zz)
    for key, v in sorted(z.items()):
        v = np.asarray(v)
        print(f"\nnormal z {key}: N={len(v)} mean z^2 {np.mean(v ** 2):.3f} max |z| {np.abs(v).max():.2f}")
    # planar, walls met at any angle: a 1-dof consistency band
    v = np.asarray(z[KIND_PLANAR, "wall"])
    lo, hi = band(len(v), dof=1)
    assert len(v) >= 20 and lo <= np.mean(v ** 2) <= hi
    # planar, face-on within 3 deg: inside the bound psi_max = sqrt(6) sigma, and not overconfident
    v = np.asarray(z[KIND_PLANAR, "face_on"])
    assert len(v) >= 50 and np.abs(v).max() <= math.sqrt(6) and np.mean(v ** 2) <= 1.0
    # corner: every wall normal inside the bound between the two bumpers' normals (sqrt(3) sigma),
    # and the sigma of a uniform over it is not overconfident
    v = np.asarray(z[KIND_CORNER, "wall"])
    assert len(v) >= 40 and np.abs(v).max() <= math.sqrt(3) + 1e-6 and np.mean(v ** 2) <= band(len(v), 1)[1]
