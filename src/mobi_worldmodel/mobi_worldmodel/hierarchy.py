"""The hierarchical map (paper §3, Fig 3): sonar lines -> walls -> halls, stereo edges -> doors,
and the building that holds them. Pure numpy; no rclpy, no world file.

Everything is in ``map`` (F_0). Inputs are what the robot sensed:

* the sonar lines of each stop's rotational scan, in that stop's frame, with their (rho, alpha)
  covariance (``ScanLine``), and the stop's merged pose in map with its covariance;
* the scan's readings (sensor position and axis in the stop frame, range), for door state;
* the world model's points (stereo vertical edges) in map with their 2x2 covariance.

Walls: every scan line is carried into map (its covariance propagated from its own and the pose's,
``line_to_map``), oriented so that its normal points away from the robot that saw it, then lines of
different stops that agree (Mahalanobis gate on (rho, alpha) with a small per-scan model error, and
overlapping or with a gap of at most ``max_gap`` along the line) are fused in information form. The
poses of the stops are correlated through the merged chain; the fusion treats the lines as
independent (a stated approximation: over a few stops the wall's covariance is somewhat optimistic).

Points on walls (``points_on_walls``): the map's points on a wall's face (a corner at a branch's
mouth, a far end) refine its line, by covariance intersection with the sonar's (both went through
the same stop poses); a point off the face of the line the others give is left out, the worst
first (a door's recess edge); points already in a door's face piece are not counted again.

Halls: two walls with opposite normals (the robot between them), ``min_width``..``max_width`` apart
and overlapping along at least ``min_overlap``: the width, direction and centreline offset of the
free space between them, with the 3x3 covariance by first order from the two walls'. The
direction is the walls' information-weighted mean (a hall's walls are parallel).

Doors: on a wall, the stereo points from ``front`` in front of its face to ``behind`` behind it
(the recess) are grouped along the wall into jambs (points within ``jamb_merge``); two neighbouring
jambs ``door_width`` apart make a door. Its centre is on the wall face, midway between the jambs,
with the covariance of the jambs along the wall and of the wall's offset across it. Two doors at
one place along a wall (a door's front edges on the wall, its recess edges on a line the sonar
drew through its panel) are one door, the front one (``one_door_per_place``).

Doors in their walls (``door_faces``): the walls, halls and doors are found again, until nothing
changes (three times at most), with each door's jamb faces as a piece of its wall (the line through
the front-most edges of its two jambs, ``door_face_piece``) and the sonar lines that are a door's
panel (behind its face by ``face_tol`` to ``behind``, within its span, ``door_panels``) left out: a
closed door's recessed panel fused into its wall moves the wall by the recess, and an open door
alone makes a wall the sonar did not see.

Door state, by sonar: a reading whose sensor axis crosses the central part of the door span at
near-normal incidence votes *closed* when its echo comes from the door plane (the panel, ``recess``
behind the face, within ``state_tol``), *open* when it comes from well beyond it. A door is open or
closed on ``min_votes`` votes and a 2:1 majority; else unknown.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

UNKNOWN, OPEN, CLOSED = 0, 1, 2
STATE_NAMES = {UNKNOWN: "unknown", OPEN: "open", CLOSED: "closed"}
CHI2_2_99 = 9.2103


def wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class HierarchySettings:
    line_sigma_rho: float = 0.01        # [m] per-scan model error added to each line's rho ...
    line_sigma_alpha: float = math.radians(0.5)  # [rad] ... and alpha before gating and fusing
    gate: float = CHI2_2_99             # Mahalanobis gate of two lines being one wall ...
    max_dalpha: float = math.radians(8.0)  # ... and their normals within this, however uncertain (a
    #                                     corner fitted as a line from stops 2 m apart differs by tens of degrees)
    max_line_range: float = 3.5         # [m] lines farther from the robot that saw them are not used
    max_gap: float = 6.0                # [m] along the line between two pieces of one wall (a specular
    #                                     wall echoes only near the foot of the normal: each stop sees
    #                                     a few cm of it, so the pieces are the stops' spacing apart)
    min_wall_length: float = 1.0        # [m] a wall is at least this long (a post seen from two stops is
    #                                     not), and a line of one stop must not be possibly a corner
    min_width: float = 1.0              # [m] hall width range
    max_width: float = 4.5
    parallel_tol: float = math.radians(4.0)  # opposite normals within this
    min_overlap: float = 1.0            # [m] the two walls of a hall overlap along at least this ...
    extend: float = 1.5                 # ... each taken to run on this far beyond what was seen of it
    front: float = 0.06                 # [m] door edges from this in front of the wall face ...
    behind: float = 0.30                # ... to this behind it (the recess)
    jamb_merge: float = 0.08            # [m] edges this close along the wall are one jamb
    face_tol: float = 0.03              # [m] jamb edges within this of the front-most are at the face
    sketch_sigma: float = 0.15          # [m] the plan's sketch: a hall side 2.5 sigma either way of it
    door_width: Tuple[float, float] = (0.6, 1.3)  # [m] jamb separation of a door ...
    door_nominal: float = 0.9           # ... the closest to this first
    door_beyond: float = 3.0            # [m] doors looked for this far beyond the wall's seen ends
    #                                     (an open door at the end of what the sonar saw of a wall)
    state_range: float = 3.0            # [m] sensors farther than this from the door do not vote
    state_incidence: float = math.radians(12.0)  # axis within this of the door's normal
    state_span: float = 0.3             # axis crosses within this fraction of the width of the centre
    state_tol: float = 0.12             # [m] echo within this of the door plane: the panel
    state_beyond: float = 0.35          # [m] echo this far beyond the door plane: open
    min_votes: int = 2
    recess: float = 0.07                # [m] nominal door recess (the panel's distance behind the face)
    wall_points: bool = True            # stereo points on a wall's face (corners, edges) refine its line
    point_tol: float = 0.03             # [m] ... when this close to the face, beyond 1 sigma of the line
    #                                     where it is (and inside the 99 % gate) ...
    point_reach: float = 5.0            # [m] ... and at most this far beyond what the sonar saw of it
    point_sigma: float = 0.005          # [m] model error of a point on a face (an edge a little off it)
    door_faces: bool = True             # a found door's jamb faces are a piece of its wall, and sonar
    #                                     pieces behind that face within its span (a closed door's
    #                                     panel) are left out of the wall (``build``'s later passes)


@dataclass
class ScanLine:
    """A sonar line of one stop: x cos(alpha) + y sin(alpha) = rho in the stop's frame."""
    rho: float
    alpha: float
    cov: np.ndarray                     # (2, 2)
    p0: np.ndarray                      # (2,) end points in the stop's frame
    p1: np.ndarray
    may_be_corner: bool = False


@dataclass
class Reading:
    """One sonar firing: sensor position and axis direction in the stop's frame, and its range."""
    origin: np.ndarray                  # (2,)
    bearing: float                      # [rad] axis direction
    range: float                        # [m] (+inf: no echo)


@dataclass
class Stop:
    pose: np.ndarray                    # (3,) merged pose of the stop in map
    cov: np.ndarray                     # (3, 3)
    lines: List[ScanLine] = field(default_factory=list)
    readings: List[Reading] = field(default_factory=list)


@dataclass
class Wall:
    id: int
    rho: float
    alpha: float                        # normal direction, away from the robots that saw it
    cov: np.ndarray                     # (2, 2) of (rho, alpha)
    u: Tuple[float, float]              # extent along the tangent (-sin a, cos a) from the foot point
    stops: set
    lines: int = 1
    name: str = ""

    @property
    def normal(self) -> np.ndarray:
        return np.array([math.cos(self.alpha), math.sin(self.alpha)])

    @property
    def tangent(self) -> np.ndarray:
        return np.array([-math.sin(self.alpha), math.cos(self.alpha)])

    def point(self, u: float) -> np.ndarray:
        return self.rho * self.normal + u * self.tangent

    @property
    def ends(self) -> Tuple[np.ndarray, np.ndarray]:
        return self.point(self.u[0]), self.point(self.u[1])

    @property
    def length(self) -> float:
        return self.u[1] - self.u[0]

    def along(self, p) -> float:
        return float(np.dot(p, self.tangent))

    def signed(self, p) -> float:
        """Distance of ``p`` behind the face (positive away from the robots that saw it)."""
        return float(np.dot(p, self.normal) - self.rho)

    def offset_var(self, u: float) -> float:
        """Variance of the wall's position across itself at along-coordinate ``u``."""
        j = np.array([1.0, -u])
        return float(j @ self.cov @ j)


@dataclass
class Hall:
    id: int
    walls: Tuple[int, int]
    width: float
    direction: float                    # [rad] in (-pi/2, pi/2]
    offset: float                       # centreline: x cos(d + pi/2) + y sin(d + pi/2) = offset
    cov: np.ndarray                     # (3, 3) of (width, direction, offset)
    ends: Tuple[np.ndarray, np.ndarray]  # centreline over the walls' overlap
    parts: List[int] = field(default_factory=list)
    name: str = ""

    @property
    def axis(self) -> np.ndarray:
        return np.array([math.cos(self.direction), math.sin(self.direction)])


@dataclass
class Door:
    id: int
    wall: int
    centre: np.ndarray                  # (2,) on the wall face
    cov: np.ndarray                     # (2, 2)
    width: float
    jambs: Tuple[np.ndarray, np.ndarray]
    points: List[int]
    normal: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0]))  # into the room
    width_var: float = 0.0
    along_width_cov: float = 0.0        # covariance of the centre along the wall with the width
    tangent: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0]))
    state: int = UNKNOWN
    votes: Tuple[int, int] = (0, 0)     # (open, closed)
    hall: int = 0
    name: str = ""
    # the front-most edges of each jamb: (mean, 2x2 covariance) in map, or None when a jamb was
    # seen only behind the face (no face line from this door)
    faces: Optional[Tuple[Tuple[np.ndarray, np.ndarray], Tuple[np.ndarray, np.ndarray]]] = None

    @property
    def values(self) -> np.ndarray:
        return np.array([self.centre[0], self.centre[1], self.width])

    @property
    def values_cov(self) -> np.ndarray:
        """3x3 covariance of (centre x, centre y, width)."""
        C = np.zeros((3, 3))
        C[:2, :2] = self.cov
        C[:2, 2] = C[2, :2] = self.along_width_cov * self.tangent
        C[2, 2] = self.width_var
        return C


@dataclass
class Hierarchy:
    walls: List[Wall]
    halls: List[Hall]
    doors: List[Door]
    building: str = ""


# --------------------------------------------------------------------------- walls
def line_to_map(rho: float, alpha: float, C: np.ndarray, X: np.ndarray, CX: np.ndarray
                ) -> Tuple[float, float, np.ndarray]:
    """(rho, alpha) of a line in a frame at pose X = (tx, ty, phi) of map, into map, with the
    covariance from the line's and the pose's (independent): a' = a + phi,
    rho' = rho + tx cos a' + ty sin a'."""
    tx, ty, phi = (float(v) for v in X)
    a = alpha + phi
    r = rho + tx * math.cos(a) + ty * math.sin(a)
    d = -tx * math.sin(a) + ty * math.cos(a)
    J_l = np.array([[1.0, d], [0.0, 1.0]])
    J_x = np.array([[math.cos(a), math.sin(a), d], [0.0, 0.0, 1.0]])
    Cm = J_l @ np.asarray(C, float) @ J_l.T + J_x @ np.asarray(CX, float) @ J_x.T
    return r, wrap(a), 0.5 * (Cm + Cm.T)


def _orient(rho: float, alpha: float, viewer: np.ndarray) -> Tuple[float, float]:
    """The same line with its normal pointing away from ``viewer``."""
    n = np.array([math.cos(alpha), math.sin(alpha)])
    if float(n @ viewer) > rho:
        return -rho, wrap(alpha + math.pi)
    return rho, alpha


def _se2_apply(X, p) -> np.ndarray:
    c, s = math.cos(X[2]), math.sin(X[2])
    return np.array([X[0] + c * p[0] - s * p[1], X[1] + s * p[0] + c * p[1]])


def model_error(alpha: float, mid: np.ndarray, s: HierarchySettings) -> np.ndarray:
    """The per-line model error as a (rho, alpha) covariance in map: ``line_sigma_rho`` across the
    line and ``line_sigma_alpha`` of a turn, both at ``mid``, the middle of what was seen. A turn
    about mid by d_alpha moves rho (in map, measured from the origin) by u d_alpha, u = mid's
    coordinate along the line: the model error of a piece seen far from the origin keeps its
    position there as well known as near it (an error added as diag() in map would turn the line
    about the map origin, and make every piece's position as loose as u sigma_alpha)."""
    u = float(np.array([-math.sin(alpha), math.cos(alpha)]) @ np.asarray(mid, float))
    J = np.array([[1.0, u], [0.0, 1.0]])
    return J @ np.diag([s.line_sigma_rho ** 2, s.line_sigma_alpha ** 2]) @ J.T


def _scan_pieces(stops: Sequence[Stop], s: HierarchySettings) -> List[dict]:
    """Every scan line within ``max_line_range`` carried into map, oriented away from its robot;
    ``key`` = (stop index, line index), ``mid`` = the middle of what it saw, in map."""
    pieces: List[dict] = []
    for k, st in enumerate(stops):
        viewer = np.asarray(st.pose[:2], float)
        for li, ln in enumerate(st.lines):
            r, a, C = line_to_map(ln.rho, ln.alpha, ln.cov, st.pose, st.cov)
            r, a = _orient(r, a, viewer)   # flipping to (-rho, alpha + pi) keeps the covariance
            n = np.array([math.cos(a), math.sin(a)])
            if r - float(n @ viewer) > s.max_line_range:
                continue
            t = np.array([-n[1], n[0]])
            e0, e1 = _se2_apply(st.pose, ln.p0), _se2_apply(st.pose, ln.p1)
            u = sorted((float(e0 @ t), float(e1 @ t)))
            Cq = C + model_error(a, 0.5 * (e0 + e1), s)
            pieces.append({"rho": r, "alpha": a, "cov": Cq, "info": np.linalg.inv(Cq), "u": u, "stops": {k}, "n": 1,
                           "corner": ln.may_be_corner, "door": False, "key": (k, li), "mid": 0.5 * (e0 + e1)})
    return pieces


def door_face_piece(door: "Door", s: HierarchySettings = HierarchySettings()) -> Optional[dict]:
    """The wall face a door's jambs give: the line through the front-most edges of its two jambs,
    normal as the door's (away from the robot), with the covariance propagated from the two face
    points' (independent) and the per-line model error; None without both faces."""
    if door.faces is None:
        return None
    (pa, Ca), (pb, Cb) = door.faces

    def line(x: np.ndarray) -> np.ndarray:
        a_, b_ = x[:2], x[2:]
        t = (b_ - a_) / float(np.linalg.norm(b_ - a_))
        n = np.array([t[1], -t[0]])
        if float(n @ door.normal) < 0:
            n = -n
        return np.array([float(n @ (0.5 * (a_ + b_))), math.atan2(n[1], n[0])])

    x0 = np.concatenate([np.asarray(pa, float), np.asarray(pb, float)])
    if float(np.linalg.norm(x0[2:] - x0[:2])) < s.door_width[0]:
        return None
    z = line(x0)
    J = np.zeros((2, 4))
    for k in range(4):
        h = 1e-6
        q = x0.copy()
        q[k] += h
        d = line(q) - z
        d[1] = wrap(d[1])
        J[:, k] = d / h
    Cx = np.zeros((4, 4))
    Cx[:2, :2], Cx[2:, 2:] = Ca, Cb
    C = J @ Cx @ J.T + model_error(float(z[1]), 0.5 * (x0[:2] + x0[2:]), s)
    C = 0.5 * (C + C.T)
    t = np.array([-math.sin(z[1]), math.cos(z[1])])
    u = sorted((float(x0[:2] @ t), float(x0[2:] @ t)))
    return {"rho": float(z[0]), "alpha": float(z[1]), "cov": C, "info": np.linalg.inv(C), "u": u, "stops": set(),
            "n": 1, "corner": False, "door": True, "key": ("door", door.id), "mid": 0.5 * (x0[:2] + x0[2:])}


def door_panels(doors: Sequence["Door"], pieces: Sequence[dict], s: HierarchySettings = HierarchySettings()
                ) -> set:
    """Keys of the scan pieces that are a door's panel, not its wall: parallel to the door's wall
    (within ``max_dalpha``), the middle of what they saw within the door's span, and behind its
    face (through the door's centre) by more than ``face_tol`` and at most ``behind`` (a closed
    door's recess)."""
    out = set()
    for d in doors:
        n = np.asarray(d.normal, float)
        t = np.array([-n[1], n[0]])
        a = math.atan2(n[1], n[0])
        for p in pieces:
            if p["door"] or abs(wrap(p["alpha"] - a)) > s.max_dalpha:
                continue
            behind = float(n @ (p["mid"] - d.centre))
            if abs(float(t @ (p["mid"] - d.centre))) <= 0.5 * d.width and s.face_tol < behind <= s.behind:
                out.add(p["key"])
    return out


def fuse_walls(stops: Sequence[Stop], s: HierarchySettings = HierarchySettings(), extra: Sequence[dict] = (),
               exclude: frozenset = frozenset()) -> List[Wall]:
    """Carry every scan line into map and fuse those of one wall (module docstring).

    Agglomerative, so the result does not depend on the order of the stops: the pair of pieces
    with the smallest Mahalanobis distance that passes the gate and the gap test is fused, until
    no pair does. ``extra``: pieces already in map (a door's face, ``door_face_piece``); a wall
    with a door in it is a wall however little of it was seen. ``exclude``: keys of scan pieces
    to leave out (``door_panels``)."""
    pieces = [p for p in _scan_pieces(stops, s) if p["key"] not in exclude] + [dict(p) for p in extra]

    def distance(p, q) -> float:
        da = wrap(p["alpha"] - q["alpha"])
        if abs(da) > s.max_dalpha:          # a corner fitted as a line from two stops: other normals
            return float("inf")
        gap = max(p["u"][0] - q["u"][1], q["u"][0] - p["u"][1])
        if gap > s.max_gap:
            return float("inf")
        dz = np.array([p["rho"] - q["rho"], da])
        d2 = float(dz @ np.linalg.solve(p["cov"] + q["cov"], dz))
        return d2 if d2 <= s.gate else float("inf")

    def fuse(p, q) -> dict:
        a_u = p["alpha"] + wrap(q["alpha"] - p["alpha"])
        I = p["info"] + q["info"]
        x = np.linalg.solve(I, p["info"] @ np.array([p["rho"], p["alpha"]]) + q["info"] @ np.array([q["rho"], a_u]))
        return {"rho": float(x[0]), "alpha": wrap(float(x[1])), "info": I, "cov": np.linalg.inv(I),
                "u": [min(p["u"][0], q["u"][0]), max(p["u"][1], q["u"][1])], "stops": p["stops"] | q["stops"],
                "n": p["n"] + q["n"], "corner": p["corner"] and q["corner"], "door": p["door"] or q["door"]}

    n = len(pieces)
    D = np.full((n, n), np.inf)
    for i in range(n):
        for j in range(i + 1, n):
            D[i, j] = distance(pieces[i], pieces[j])
    alive = [True] * n
    while n > 1:
        i, j = np.unravel_index(int(np.argmin(D)), D.shape)
        if not np.isfinite(D[i, j]):
            break
        pieces[i] = fuse(pieces[i], pieces[j])
        alive[j] = False
        D[j, :] = D[:, j] = np.inf
        for k in range(len(pieces)):
            if k != i and alive[k]:
                d = distance(pieces[i], pieces[k])
                D[min(i, k), max(i, k)] = d
    out = []
    for w, ok in zip(pieces, alive):
        if not ok:
            continue
        if not w["door"] and (w["u"][1] - w["u"][0] < s.min_wall_length or (len(w["stops"]) < 2 and w["corner"])):
            continue
        out.append(Wall(id=len(out) + 1, rho=w["rho"], alpha=w["alpha"], cov=0.5 * (w["cov"] + w["cov"].T),
                        u=(w["u"][0], w["u"][1]), stops=w["stops"], lines=w["n"]))
    return out


def points_on_walls(walls: Sequence[Wall], points: Dict[int, Tuple[np.ndarray, np.ndarray]],
                    s: HierarchySettings = HierarchySettings(), exclude: frozenset = frozenset()) -> List[Wall]:
    """Each wall's line refined by the stereo points on its face (module docstring).

    A point p (2x2 covariance C_p) is on wall (rho, alpha) when it lies within ``point_tol`` of
    the face beyond the line's sigma across itself where p is (a recess edge is 7 cm or more
    behind), passes the 99 % gate of the one-dof residual n.p - rho (the wall's offset variance
    where p is, n' C_p n and ``point_sigma``^2), and lies at most ``point_reach`` beyond the ends
    the sonar saw. The points and the sonar lines went through the same stop poses, so their
    errors are correlated by an unknown amount: the line is their covariance intersection, the
    minimum of w times the sonar prior's information form plus (1 - w) times the points' squared
    residuals (Gauss-Newton, three steps), w in [0.05, 1] the one of the least determinant of the
    fused covariance. A point off the face of the line the other points and the sonar give is left
    out, the worst first, one at a time: a recess edge that the sonar's line alone could not tell
    from the face pulls the line towards itself when it is fitted with it, and falls off the face
    of the others'. Points on the face of the refined line are then added, and the same again
    (three rounds at most). A point is measured once per wall
    (a corner refines both of its walls); ``exclude``: ids of points already in a wall as a door's
    jamb face (``door_face_piece``), not counted twice."""
    if not s.wall_points or not points:
        return list(walls)
    ids = [k for k in sorted(points) if k not in exclude]
    if not ids:
        return list(walls)
    P = np.array([np.asarray(points[k][0], float)[:2] for k in ids])
    C = np.array([np.asarray(points[k][1], float)[:2, :2] for k in ids])
    out = []
    for w in walls:
        I0 = np.linalg.inv(w.cov)
        x0 = np.array([w.rho, w.alpha])
        x, cov = x0, w.cov
        sel = _on_face(x0, w.cov, w.u, P, C, s)
        dropped = np.zeros(len(ids), bool)
        for _ in range(3):
            # the worst point that is off the face of the line the others give is dropped, one
            # at a time (a recess edge pulls the line towards itself when it is fitted with it)
            while np.any(sel):
                x, cov = _refine_line(x0, I0, P[sel], C[sel], s)
                worst, score = -1, 1.0
                for i in np.flatnonzero(sel):
                    m = sel.copy()
                    m[i] = False
                    xi, ci = _refine_line(x0, I0, P[m], C[m], s) if np.any(m) else (x0, w.cov)
                    sc = float(_face_scores(xi, ci, P[i:i + 1], C[i:i + 1], s)[0][0])
                    if sc > score:
                        worst, score = i, sc
                if worst < 0:
                    break
                sel[worst], dropped[worst] = False, True
            if not np.any(sel):
                x, cov = x0, w.cov
                break
            # points on the face of the refined line that were not on the sonar's alone
            more = _on_face(x, cov, w.u, P, C, s) & ~sel & ~dropped
            if not np.any(more):
                break
            sel |= more
        if np.any(sel):
            x, cov = _refine_line(x0, I0, P[sel], C[sel], s)
            w = Wall(id=w.id, rho=float(x[0]), alpha=wrap(float(x[1])), cov=0.5 * (cov + cov.T), u=w.u,
                     stops=w.stops, lines=w.lines, name=w.name)
        out.append(w)
    return out


def _face_scores(x: np.ndarray, cov: np.ndarray, P: np.ndarray, C: np.ndarray, s: HierarchySettings
                 ) -> Tuple[np.ndarray, np.ndarray]:
    """(score, u) of points P (covariances C) against the face of line x = (rho, alpha), cov: a
    point is on the face when its score is at most 1 (within ``point_tol`` plus the line's sigma
    across itself there, and inside the 99 % gate); u its coordinate along the line."""
    n = np.array([math.cos(x[1]), math.sin(x[1])])
    u = P @ np.array([-math.sin(x[1]), math.cos(x[1])])
    y = P @ n - x[0]
    var = np.einsum("i,kij,j->k", n, C, n) + s.point_sigma ** 2
    off = cov[0, 0] - 2.0 * u * cov[0, 1] + u * u * cov[1, 1]     # the line's variance across itself at u
    return np.maximum(np.abs(y) / (s.point_tol + np.sqrt(off)), y * y / (6.635 * (var + off))), u


def _on_face(x: np.ndarray, cov: np.ndarray, u_seen, P: np.ndarray, C: np.ndarray, s: HierarchySettings
             ) -> np.ndarray:
    """Which of the points P (covariances C) are on the face of line x = (rho, alpha), cov, and
    at most ``point_reach`` beyond what the sonar saw (``u_seen``)."""
    score, u = _face_scores(x, cov, P, C, s)
    return (score <= 1.0) & (u >= u_seen[0] - s.point_reach) & (u <= u_seen[1] + s.point_reach)


def _refine_line(x0: np.ndarray, I0: np.ndarray, Ps: np.ndarray, Cs: np.ndarray, s: HierarchySettings
                 ) -> Tuple[np.ndarray, np.ndarray]:
    """The covariance intersection of a line's prior (x0, information I0) with points on it."""
    def normal_eq(x):
        nn = np.array([math.cos(x[1]), math.sin(x[1])])
        tt = np.array([-math.sin(x[1]), math.cos(x[1])])
        r = Ps @ nn - x[0]
        R = np.einsum("i,kij,j->k", nn, Cs, nn) + s.point_sigma ** 2
        H = np.column_stack([-np.ones(len(r)), Ps @ tt])
        return H.T @ (H / R[:, None]), H.T @ (r / R)

    # the points and the sonar lines went through the same stop poses, so their errors are
    # correlated by an unknown amount; the weight w of the prior against the points' information
    # is the one of the least determinant of the result
    Ip, _ = normal_eq(x0)
    omegas = np.linspace(0.05, 1.0, 20)
    dets = [np.linalg.det(om * I0 + (1.0 - om) * Ip) for om in omegas]
    om = float(omegas[int(np.argmax(dets))])
    x = x0.copy()
    I = I0
    for _ in range(3):
        Ip, gp = normal_eq(x)
        I = om * I0 + (1.0 - om) * Ip
        x = x - np.linalg.solve(I, om * (I0 @ (x - x0)) + (1.0 - om) * gp)
    return x, np.linalg.inv(I)


# --------------------------------------------------------------------------- halls
def _hall_params(wi: Wall, wj: Wall, x0: np.ndarray, wt: float = 0.5) -> np.ndarray:
    """(width at x0, direction mod pi, centreline offset) of the space between two walls.

    The direction is the walls' (a hall's walls are parallel), weighted ``wt`` for wi and
    1 - wt for wj; the centreline runs that way through the point of the walls' bisector nearest
    x0."""
    ni, nj = wi.normal, wj.normal
    m = ni - nj
    mn = float(np.linalg.norm(m))
    m = m / mn
    c = (wi.rho - wj.rho) / mn
    width = -((ni @ x0 - wi.rho) + (nj @ x0 - wj.rho))
    # wi's normal and wj's turned by pi agree up to the walls' disagreement: their weighted mean
    a = wi.alpha + (1.0 - wt) * wrap(wj.alpha + math.pi - wi.alpha)
    d = a - math.pi / 2
    d = (d + math.pi / 2) % math.pi - math.pi / 2    # (-pi/2, pi/2]
    # offset of the centreline in the normal form of direction d: n_d = (cos(d + pi/2), sin(d + pi/2))
    nd = np.array([math.cos(d + math.pi / 2), math.sin(d + math.pi / 2)])
    pc = x0 + (c - float(m @ x0)) * m
    return np.array([width, d, float(nd @ pc)])


def find_halls(walls: Sequence[Wall], viewers: Sequence[np.ndarray],
               s: HierarchySettings = HierarchySettings()) -> List[Hall]:
    """Pairs of opposite walls with the robot between them (module docstring)."""
    pairs = []
    for a in range(len(walls)):
        for b in range(a + 1, len(walls)):
            wi, wj = walls[a], walls[b]
            if abs(wrap(wi.alpha - wj.alpha - math.pi)) > s.parallel_tol:
                continue
            t = wi.tangent
            uj = sorted(float(p @ t) for p in wj.ends)
            # a specular wall echoes only near the feet of the normals from the stops: each wall
            # is taken to run on beyond what was seen of it by `extend`
            lo = max(wi.u[0], uj[0]) - s.extend
            hi = min(wi.u[1], uj[1]) + s.extend
            if hi - lo < s.min_overlap:
                continue
            between = [v for v in viewers if wi.signed(v) < 0 and wj.signed(v) < 0
                       and lo - 0.5 <= float(v @ t) <= hi + 0.5]
            if not between:
                continue
            mid = 0.5 * (lo + hi)
            pm = wi.point(mid)
            x0 = pm - 0.5 * wi.normal * max(0.0, -wj.signed(pm))
            # the direction weighted by the walls' information (1 / var alpha)
            wt = float(wj.cov[1, 1] / (wi.cov[1, 1] + wj.cov[1, 1]))
            p = _hall_params(wi, wj, x0, wt)
            if not (s.min_width <= p[0] <= s.max_width):
                continue
            pairs.append((hi - lo, a, b, lo, hi, x0, p, wt))
    pairs.sort(key=lambda q: -q[0])
    halls: List[Hall] = []
    used = set()
    for ov, a, b, lo, hi, x0, p, wt in pairs:
        if a in used or b in used:
            # a wall already in a hall: the other wall is a part of the same hall when it agrees
            for h in halls:
                if (a in used and walls[a].id in h.parts) or (b in used and walls[b].id in h.parts):
                    if abs(wrap(2 * (p[1] - h.direction))) < 2 * s.parallel_tol and abs(p[2] - h.offset) < 0.15:
                        for w in (walls[a], walls[b]):
                            if w.id not in h.parts:
                                h.parts.append(w.id)
                        used.update((a, b))
            continue
        wi, wj = walls[a], walls[b]
        # first-order covariance of (width, direction, offset) from the two walls' (rho, alpha)
        Cw = np.zeros((4, 4))
        Cw[:2, :2], Cw[2:, 2:] = wi.cov, wj.cov
        J = np.zeros((3, 4))
        base = np.array([wi.rho, wi.alpha, wj.rho, wj.alpha])
        for k in range(4):
            h = 1e-6
            q = base.copy()
            q[k] += h
            wi2 = Wall(0, q[0], q[1], wi.cov, wi.u, set())
            wj2 = Wall(0, q[2], q[3], wj.cov, wj.u, set())
            d = _hall_params(wi2, wj2, x0, wt) - p
            d[1] = wrap(2 * d[1]) / 2
            J[:, k] = d / h
        C = J @ Cw @ J.T
        ax = np.array([math.cos(p[1]), math.sin(p[1])])
        nd = np.array([-ax[1], ax[0]])
        foot = p[2] * nd
        us = sorted(float(e @ ax) for w in (wi, wj) for e in w.ends)
        lo_c, hi_c = sorted((float(wi.point(lo) @ ax), float(wi.point(hi) @ ax)))
        halls.append(Hall(id=0, walls=(wi.id, wj.id), width=float(p[0]), direction=float(p[1]), offset=float(p[2]),
                          cov=0.5 * (C + C.T), ends=(foot + min(lo_c, us[0]) * ax, foot + max(hi_c, us[-1]) * ax),
                          parts=[wi.id, wj.id]))
        used.update((a, b))
    return halls


# --------------------------------------------------------------------------- doors
def sketch_support(ph: "PlanHall", side: float, s: HierarchySettings) -> Wall:
    """One side of a plan hall (``side`` +1 left, -1 right of its axis) as a line to look for
    doors along where no wall was found; its normal points out of the hall."""
    d = ph.p1 - ph.p0
    L = float(np.linalg.norm(d))
    ax = d / L
    left = np.array([-ax[1], ax[0]])
    n = side * left
    a = math.atan2(n[1], n[0])
    q0 = ph.p0 + side * 0.5 * ph.width * left
    rho = float(n @ q0)
    t = np.array([-math.sin(a), math.cos(a)])
    u = sorted((float(q0 @ t), float((q0 + d) @ t)))
    return Wall(id=0, rho=rho, alpha=a, cov=np.diag([s.sketch_sigma ** 2, math.radians(2.0) ** 2]),
                u=(u[0], u[1]), stops=set())


def find_doors(walls: Sequence[Wall], points: Dict[int, Tuple[np.ndarray, np.ndarray]],
               s: HierarchySettings = HierarchySettings(), viewers: Sequence[np.ndarray] = (),
               sketch: Sequence[Wall] = ()) -> List[Door]:
    """Pairs of jambs (stereo edges at a wall, in front of it to its recess) a door width apart,
    looked for along every found wall over what was seen of it and beside every stop on its side
    (the robot drove along it), ``door_beyond`` on; then along the sides of the plan's halls
    (``sketch``, re-aligned on the found halls where they are) with the sketch's tolerance, for
    walls the sonar has not found yet. A door's centre is on the face its jambs' front edges
    give, its normal points away from the robot."""
    doors: List[Door] = []
    claimed = set()
    supports = [(w, s.front, s.behind, True) for w in sorted(walls, key=lambda w: -w.length)]
    supports += [(w, s.sketch_sigma * 2.5, s.sketch_sigma * 2.5 + s.behind, False) for w in sketch]
    for w, front, behind, extend in supports:
        beside = [w.along(v) for v in viewers if -s.max_line_range < w.signed(v) < 0] if extend else []
        u_lo = min([w.u[0]] + beside) - (s.door_beyond if extend else 0.0)
        u_hi = max([w.u[1]] + beside) + (s.door_beyond if extend else 0.0)
        near = []
        for pid, (p, C) in points.items():
            if pid in claimed:
                continue
            d = w.signed(p)
            u = w.along(p)
            if -front <= d <= behind and u_lo <= u <= u_hi:
                var_u = float(w.tangent @ C @ w.tangent)
                var_d = float(w.normal @ C @ w.normal)
                near.append((u, max(var_u, 1e-8), pid, d, max(var_d, 1e-8)))
        near.sort()
        jambs = []
        for u, var, pid, d, var_d in near:
            if jambs and u - jambs[-1]["u_max"] <= s.jamb_merge:
                j = jambs[-1]
            else:
                j = {"items": [], "u_max": u}
                jambs.append(j)
            j["items"].append((u, var, pid, d, var_d))
            j["u_max"] = u
        for j in jambs:
            # the jamb's position along the wall: information-weighted over its edges
            wts = np.array([1.0 / it[1] for it in j["items"]])
            us = np.array([it[0] for it in j["items"]])
            j["u"] = float(wts @ us / wts.sum())
            j["var"] = float(1.0 / wts.sum())
            j["pids"] = [it[2] for it in j["items"]]
        # pairs of neighbouring jambs a door width apart, the closest to the nominal width first
        pairs = sorted(((abs(jambs[k + 1]["u"] - jambs[k]["u"] - s.door_nominal), k) for k in range(len(jambs) - 1)
                        if s.door_width[0] <= jambs[k + 1]["u"] - jambs[k]["u"] <= s.door_width[1]))
        taken = set()
        for _, k in pairs:
            if k in taken or k + 1 in taken:
                continue
            a, b = jambs[k], jambs[k + 1]
            taken.update((k, k + 1))
            uc = 0.5 * (a["u"] + b["u"])
            # across the wall: the jambs' front-most edges (the face, not the recess; an
            # extrapolated wall line tilts by its angle error times the distance)
            items = a["items"] + b["items"]
            d_min = min(it[3] for it in items)
            face = [it for it in items if it[3] < d_min + s.face_tol]
            wts = np.array([1.0 / it[4] for it in face])
            d_face = float(wts @ np.array([it[3] for it in face]) / wts.sum())
            var_n = float(1.0 / wts.sum())
            c = w.point(uc) + d_face * w.normal
            var_u = 0.25 * (a["var"] + b["var"])
            C = var_u * np.outer(w.tangent, w.tangent) + var_n * np.outer(w.normal, w.normal)
            faces = []
            for jmb in (a, b):             # each jamb's front-most edges, information-weighted
                fr = [points[it[2]] for it in jmb["items"] if it[3] < d_min + s.face_tol]
                if not fr:
                    break
                infos = [np.linalg.inv(np.asarray(Cp, float) + 1e-10 * np.eye(2)) for _, Cp in fr]
                P = np.linalg.inv(sum(infos))
                faces.append((P @ sum(I @ np.asarray(q, float) for I, (q, _) in zip(infos, fr)), 0.5 * (P + P.T)))
            doors.append(Door(id=0, wall=w.id, centre=c, cov=C, width=float(b["u"] - a["u"]),
                              jambs=(w.point(a["u"]) + d_face * w.normal, w.point(b["u"]) + d_face * w.normal),
                              points=a["pids"] + b["pids"], normal=w.normal.copy(),
                              width_var=a["var"] + b["var"], along_width_cov=0.5 * (b["var"] - a["var"]),
                              tangent=w.tangent, faces=tuple(faces) if len(faces) == 2 else None))
            claimed.update(a["pids"] + b["pids"])
    return one_door_per_place(doors, s)


def one_door_per_place(doors: Sequence[Door], s: HierarchySettings = HierarchySettings()) -> List[Door]:
    """Two doors at one place along a wall are one door: a door's front edges and its recess edges
    can be found as two doors on two lines (the wall, and a line through the recessed panel that
    the sonar fused with the wall further on, or the plan's sketch). Doors facing the same way
    (normals within ``max_dalpha``) whose centres are within half the narrower width along the
    wall and within ``front + behind`` across it are one; the front-most (nearest the robots,
    along the first one's normal: its face is the wall's) is kept, with the others' edges added
    to its points."""
    groups: List[List[Door]] = []
    for d in doors:
        for g in groups:
            k = g[0]
            if float(np.asarray(k.normal) @ np.asarray(d.normal)) < math.cos(s.max_dalpha):
                continue
            rel = d.centre - k.centre
            if (abs(float(np.asarray(k.tangent) @ rel)) <= 0.5 * min(k.width, d.width)
                    and abs(float(np.asarray(k.normal) @ rel)) <= s.front + s.behind):
                g.append(d)
                break
        else:
            groups.append([d])
    kept = []
    for g in groups:
        n = np.asarray(g[0].normal, float)
        front = min(g, key=lambda d: float(n @ d.centre))
        for d in g:
            if d is not front:
                front.points = list(front.points) + [p for p in d.points if p not in front.points]
        kept.append(front)
    return [d for d in doors if any(d is k for k in kept)]


def door_line(door: Door) -> Wall:
    """The door's own line (through its centre, normal into the room), for its state."""
    a = math.atan2(door.normal[1], door.normal[0])
    return Wall(id=door.wall, rho=float(door.normal @ door.centre), alpha=a, cov=np.eye(2) * 1e-4,
                u=(0.0, 0.0), stops=set())


def door_state(door: Door, wall: Wall, stops: Sequence[Stop], s: HierarchySettings = HierarchySettings()
               ) -> Tuple[int, int, int]:
    """(state, open votes, closed votes) from the sonar readings of every stop (module docstring)."""
    n = wall.normal
    t = wall.tangent
    uc = float(door.centre @ t)
    n_open = n_closed = 0
    for st in stops:
        for rd in st.readings:
            o = _se2_apply(st.pose, rd.origin)
            if np.linalg.norm(o - door.centre) > s.state_range:
                continue
            b = st.pose[2] + rd.bearing
            ax = np.array([math.cos(b), math.sin(b)])
            cos_i = float(ax @ n)
            if cos_i < math.cos(s.state_incidence):
                continue
            lam = (wall.rho - float(o @ n)) / cos_i          # along the axis to the wall face
            if lam <= 0:
                continue
            hit = o + lam * ax
            if abs(float(hit @ t) - uc) > s.state_span * door.width:
                continue
            r = rd.range
            if not math.isfinite(r):
                continue
            panel = lam + s.recess / cos_i
            if abs(r - panel) <= s.state_tol:
                n_closed += 1
            elif r >= panel + s.state_beyond:
                n_open += 1
    state = UNKNOWN
    if n_open >= s.min_votes and n_open >= 2 * n_closed:
        state = OPEN
    elif n_closed >= s.min_votes and n_closed >= 2 * n_open:
        state = CLOSED
    return state, n_open, n_closed


# --------------------------------------------------------------------------- naming
@dataclass(frozen=True)
class PlanHall:
    """A hall of the a-priori plan, carried into map through the plan's start pose."""
    id: str
    p0: np.ndarray
    p1: np.ndarray
    width: float


@dataclass(frozen=True)
class PlanDoor:
    id: str
    hall: str
    at: float                            # along the plan hall's axis from p0 [m]
    side: str                            # left | right of the axis
    width: float


def name_halls(h: Hierarchy, plan_halls: Sequence[PlanHall], angle_tol: float = math.radians(10.0),
               offset_tol: float = 0.6, width_tol: float = 0.3) -> List[PlanHall]:
    """Join found halls to the plan's where the geometry agrees (in place), and return the plan's
    halls with every joined one re-aligned on the found one (its direction, centreline and width
    replaced; the distances along it kept).

    A hall takes the name of the plan hall whose axis has its direction (mod pi) within
    ``angle_tol``, whose middle is within ``offset_tol`` of the found centreline, and whose width
    is within ``width_tol`` (relative)."""
    aligned = {ph.id: ph for ph in plan_halls}
    for hall in h.halls:
        best, best_cost = None, float("inf")
        nd = np.array([-math.sin(hall.direction), math.cos(hall.direction)])
        for ph in plan_halls:
            d = ph.p1 - ph.p0
            L = float(np.linalg.norm(d))
            if L < 1e-9:
                continue
            da = abs(wrap(2 * (math.atan2(d[1], d[0]) - hall.direction))) / 2
            off = abs(float(0.5 * (ph.p0 + ph.p1) @ nd) - hall.offset)
            if da > angle_tol or off > offset_tol or abs(ph.width - hall.width) > width_tol * ph.width:
                continue
            cost = da / angle_tol + off / offset_tol
            if cost < best_cost:
                best, best_cost = ph, cost
        if best is None or any(o.name == best.id for o in h.halls):
            continue
        hall.name = best.id
        d = best.p1 - best.p0
        L = float(np.linalg.norm(d))
        ax = np.array([math.cos(hall.direction), math.sin(hall.direction)])
        if float(ax @ d) < 0:
            ax = -ax
        mid = 0.5 * (best.p0 + best.p1)
        mid = mid + (hall.offset - float(mid @ nd)) * nd
        aligned[best.id] = PlanHall(best.id, mid - 0.5 * L * ax, mid + 0.5 * L * ax, float(hall.width))
    return [aligned[ph.id] for ph in plan_halls]


def name_doors(h: Hierarchy, plan_halls: Sequence[PlanHall], plan_doors: Sequence[PlanDoor],
               along_tol: float = 0.6, across_tol: float = 0.4) -> None:
    """Found doors take the name of the plan door (on its hall, re-aligned where found, at its
    side, half the hall's width out) nearest along its hall within ``along_tol`` and across within
    ``across_tol``, one to one (in place)."""
    halls = {ph.id: ph for ph in plan_halls}
    cands = []
    for door in h.doors:
        for pd in plan_doors:
            ph = halls.get(pd.hall)
            if ph is None:
                continue
            d = ph.p1 - ph.p0
            L = float(np.linalg.norm(d))
            if L < 1e-9:
                continue
            ax = d / L
            left = np.array([-ax[1], ax[0]])
            sgn = 1.0 if pd.side == "left" else -1.0
            rel = door.centre - ph.p0
            along = abs(float(rel @ ax) - pd.at)
            across = abs(sgn * float(rel @ left) - 0.5 * ph.width)
            if along <= along_tol and across <= across_tol:
                cands.append((along + across, door.id, pd.id, door))
    used_d, used_p = set(), set()
    for _, did, pid, door in sorted(cands, key=lambda c: c[0]):
        if did in used_d or pid in used_p:
            continue
        door.name = pid
        used_d.add(did)
        used_p.add(pid)


def build(stops: Sequence[Stop], points: Dict[int, Tuple[np.ndarray, np.ndarray]],
          s: HierarchySettings = HierarchySettings(), plan_halls: Sequence[PlanHall] = (),
          plan_doors: Sequence[PlanDoor] = (), building: str = "") -> Hierarchy:
    """The whole hierarchy from the stops' sonar and the map's points, named from the plan."""
    viewers = [np.asarray(st.pose[:2], float) for st in stops]

    def layers(extra=(), exclude=frozenset(), in_doors=frozenset()) -> Tuple[Hierarchy, list]:
        walls = points_on_walls(fuse_walls(stops, s, extra, exclude), points, s, in_doors)
        h = Hierarchy(walls=walls, halls=find_halls(walls, viewers, s), doors=[], building=building)
        aligned = name_halls(h, plan_halls) if plan_halls else []
        sketch = [sketch_support(ph, side, s) for ph in aligned for side in (1.0, -1.0)]
        h.doors = find_doors(walls, points, s, viewers, sketch)
        return h, aligned

    h, aligned = layers()
    seen = {(0, frozenset())}
    for _ in range(3 if s.door_faces else 0):
        # again with the doors' faces as pieces of their walls and their panels out of them (a
        # closed door's recessed panel fused in moves the wall by the recess, and a door's front
        # edges may then fall outside the wall's band); until nothing changes, three times at most
        for k, d in enumerate(h.doors):
            d.id = -(k + 1)                # keys of the face pieces within this pass
        extra = [p for p in (door_face_piece(d, s) for d in h.doors) if p is not None]
        panels = frozenset(door_panels(h.doors, _scan_pieces(stops, s), s))
        key = (len(extra), panels)
        if key in seen:
            break
        seen.add(key)
        in_doors = frozenset(k for d in h.doors if door_face_piece(d, s) is not None for k in d.points)
        h, aligned = layers(extra, panels, in_doors)
    walls, halls = h.walls, h.halls
    for d in h.doors:
        d.state, o, c = door_state(d, door_line(d), stops, s)
        d.votes = (o, c)
    # ids: walls 1..W, halls and doors after them (unique within one hierarchy)
    nid = len(walls)
    for hll in halls:
        nid += 1
        hll.id = nid
    for d in h.doors:
        nid += 1
        d.id = nid
        for hll in halls:
            if d.wall in hll.parts:
                d.hall = hll.id
    if plan_halls:
        name_doors(h, aligned, plan_doors)
    return h
