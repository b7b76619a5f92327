"""Polaroid-like sonar physics by the image-source method (paper section 4.3, SCIENCE.md section 5).

Pure module: numpy only, no rclpy, no message types. Everything is 2-D in ``map`` [m, rad]; walls are
vertical, so the echo geometry is the floor-plane projection.

A sensor sits at ``S`` (2,) with its axis at angle ``theta``; its detection cone has half angle
``h`` (15 deg). One firing collects every *candidate echo* below, drops those whose return path is
blocked, those beyond ``max_range`` and those whose strength (times a per-reading fading factor) is
below the detection threshold, and reports the first one that arrives (smallest range). Strength is
an amplitude relative to a plane echo at normal incidence from ``ref_range``:

* two-way beam pattern ``g(a) = exp(-beam_falloff * (a / h)^2)`` for an echo leaving/arriving at
  angle ``a`` off the axis, and 0 beyond the cone (``a > h``);
* ``plane`` (mirror echo): foot ``F`` of the perpendicular from ``S`` to a face; only if ``F`` lies
  on the segment and ``a(F - S) <= h``; range ``|F - S|`` (the perpendicular distance);
  strength ``rho_plane * g(a) * ref_range / r`` (the image source at 2r spreads as 1/(2r));
* ``diffuse`` (rough faces only): every point ``P`` of the face inside the cone, range ``|P - S|``,
  strength ``rho_diffuse * |cos b| * g(a) * (ref_range / r)^2`` (Lambertian, b = incidence);
  the face part inside the cone is sampled at ``diffuse_samples`` points plus its nearest point;
* ``dihedral`` (concave corner ``V``): a retro-reflector, returns from its vertex whenever ``V`` is
  in the cone and ``S`` is in its free-space wedge; range ``|S - V|``, strength
  ``rho_dihedral * g(a) * ref_range / r`` (strong: over the whole cone up to
  ``rho_dihedral * exp(-beam_falloff) * ref_range / threshold`` metres);
* ``edge`` (convex vertical edge ``E``): diffraction, range ``|S - E|``, strength
  ``rho_edge * g(a) * (ref_range / r)^2`` (weak: on the axis only up to
  ``ref_range * sqrt(rho_edge / threshold)``);
* ``post`` (round post, centre ``C``, radius ``c``): the specular point on the cylinder, range
  ``|S - C| - c``, strength ``rho_post * g(a) * sqrt(c / (2 r)) * ref_range / r`` (a cylinder's
  echo; ``a`` is the angle of ``C - S`` off the axis). Detected iff ``a <= a_max(r)`` with
  ``a_max(r) = h * sqrt(ln(rho_post sqrt(c/2r) ref_range / (r threshold)) / beam_falloff)``;
* ``multipath`` (double bounce): ``S'`` = ``S`` mirrored in a specular face j (the image source);
  the echo leaves ``S`` inside the cone towards ``Q`` on face j, then meets a second face i at
  normal incidence (foot ``F`` of the perpendicular from ``S'``) or a dihedral ``V``, and returns
  the same way. Range = half the round-trip path = ``|S' - F|`` (or ``|S' - V|``); strength
  ``rho_mirror * rho_second * g(a(Q - S)) * ref_range / r``;
* ``crosstalk`` (only between sensors fired in the same slot): sensor src's chirp mirrored by a face
  into sensor rcv's cone; range = half the path ``|S_rcv - S_src'| / 2``, strength
  ``rho_plane * exp(-beam_falloff (a_src^2 + a_rcv^2) / (2 h^2)) * ref_range / r``.

A return path (one or two legs) is blocked when it crosses any face or round post strictly between
its ends. Reading noise: ``r_meas = r (1 + noise_rel (1 + threshold / s) n)``, n ~ N(0, 1), s the
echo's strength: about 1 % of the reading for strong echoes, more for echoes near threshold.
REP-117: +inf when nothing echoes within ``max_range`` (or the noisy reading exceeds it), -inf when
the first echo is closer than ``min_range``.

Implementation: every mechanism is evaluated for all sensors of a firing at once (numpy arrays over
sensors x faces / points / mirror pairs). Two shortcuts leave the result unchanged: the (mirror,
target) pairs that no sensor position could use are dropped once per scene (a face whose normal
strip misses the mirror, a dihedral whose wedge misses it or is hidden from it by one face), and
when the cones hold many faces, faces hidden behind a single other face are dropped before the
mirror and diffuse stages. For speed the per-scene constants (face, point and mirror-pair columns)
are split into contiguous x / y arrays once in the constructor, the stages work component-wise, and the
multipath and crosstalk stages drop a (sensor, pair) at the first test it fails; the arithmetic and
the candidate order are those of the dense formulation, so results (and the fading draws) are
bit-identical to it. ``reference_first_echo`` is the same physics written one face at a time
in plain Python; the tests and the benchmark check the two agree.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Sequence

import numpy as np

__all__ = ["SonarModelSettings", "SonarScene", "SonarRing", "SonarModel", "SonarReading", "MECHANISMS",
           "beam_gain", "post_max_off_axis", "rotational_scan", "reference_first_echo", "scan_phenomena",
           "plot_rotational_scan", "wall_of"]

MECHANISMS = ("none", "plane", "diffuse", "dihedral", "edge", "post", "multipath", "crosstalk")
_NONE, _PLANE, _DIFFUSE, _DIHEDRAL, _EDGE, _POST, _MULTI, _CROSS = range(8)
_EPS = 1e-9


@dataclass(frozen=True)
class SonarModelSettings:
    """Echo-strength model and noise of the simulated sonar (see the module docstring)."""

    threshold: float = field(default=0.01, metadata={
        "description": "detection threshold on echo amplitude, relative to a normal plane echo at ref_range"})
    ref_range: float = field(default=1.0, metadata={"description": "reference range of the amplitude scale [m]"})
    beam_falloff: float = field(default=2.0, metadata={
        "description": "two-way beam pattern g(a) = exp(-beam_falloff (a/h)^2); g at the cone edge = exp(-beam_falloff)"})
    rho_specular_plane: float = field(default=1.0, metadata={"description": "plane echo reflectivity of a smooth face"})
    rho_rough_plane: float = field(default=0.7, metadata={"description": "plane (normal) echo reflectivity of a rough face"})
    rho_diffuse: float = field(default=0.15, metadata={"description": "diffuse (Lambertian) reflectivity of a rough face"})
    rho_dihedral: float = field(default=0.5, metadata={"description": "reflectivity of a concave dihedral (corner)"})
    rho_edge: float = field(default=0.02, metadata={"description": "diffraction strength of a convex edge"})
    rho_post: float = field(default=1.0, metadata={"description": "reflectivity of a round post (times sqrt(c/2r))"})
    rho_mirror: float = field(default=0.9, metadata={"description": "loss factor of the first (mirror) bounce of a multipath echo"})
    fading_sigma: float = field(default=0.2, metadata={
        "description": "sigma of the log-normal fading of each echo's amplitude per reading (0: none)"})
    noise_rel: float = field(default=0.01, metadata={"description": "range noise sigma as a fraction of the reading"})
    diffuse_samples: int = field(default=12, metadata={"description": "samples along a rough face's part in the cone"})
    multipath: bool = field(default=True, metadata={"description": "model double-bounce echoes"})
    crosstalk: bool = field(default=True, metadata={"description": "model echoes of sensors fired in the same slot"})

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if f.type in ("bool",) or isinstance(v, bool):
                if not isinstance(v, bool):
                    raise ValueError(f"{f.name}: must be a bool, got {v!r}")
                continue
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{f.name}: must be a finite number, got {v!r}")
        for name in ("threshold", "ref_range", "beam_falloff", "rho_specular_plane", "rho_dihedral"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)!r}")
        for name in ("rho_rough_plane", "rho_diffuse", "rho_edge", "rho_post", "rho_mirror",
                     "fading_sigma", "noise_rel"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: must be >= 0, got {getattr(self, name)!r}")
        if int(self.diffuse_samples) != self.diffuse_samples or self.diffuse_samples < 2:
            raise ValueError(f"diffuse_samples: must be an integer >= 2, got {self.diffuse_samples!r}")


def beam_gain(alpha, half_angle: float, falloff: float) -> np.ndarray:
    """Two-way beam pattern g(a) = exp(-falloff (a/h)^2) for a <= h, else 0. ``alpha`` [rad]."""
    a = np.asarray(alpha, dtype=float)
    return np.where(a <= half_angle * (1 + 1e-9), np.exp(-falloff * (a / half_angle) ** 2), 0.0)


def post_max_off_axis(r: float, radius: float, half_angle: float, s: SonarModelSettings) -> float:
    """Largest off-axis angle [rad] at which a round post at range ``r`` is detected (no fading):
    a_max = h sqrt(ln(rho_post sqrt(c/2r) ref/(r thr)) / falloff), clipped to [0, h]; -1 if never."""
    peak = s.rho_post * math.sqrt(radius / (2 * r)) * s.ref_range / r
    if peak < s.threshold:
        return -1.0
    return min(half_angle, half_angle * math.sqrt(math.log(peak / s.threshold) / s.beam_falloff))


def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _dot(a, b):
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]


def _norm(a):
    return np.sqrt(a[..., 0] ** 2 + a[..., 1] ** 2)


@dataclass(frozen=True, eq=False)
class SonarScene:
    """The geometry the sonar sees, in ``map`` [m]. Built from a World (``from_world``) or by hand.

    segments (N, 4) [x0, y0, x1, y1]; seg_specular (N,) bool; seg_owner (N,) str;
    concave (M, 2) dihedral vertices with concave_wedge (M, 2, 2): unit vectors (d_a, d_b) along the
    two faces, free space counter-clockwise from d_a to d_b (< 180 deg); convex (K, 2) edges with
    convex_wedge (K, 2, 2) (free space > 180 deg, or d_a == d_b for a free wall end) or None;
    posts (P, 3) x, y, radius.
    """

    segments: np.ndarray
    seg_specular: np.ndarray
    seg_owner: list
    concave: np.ndarray
    concave_owner: list
    convex: np.ndarray
    convex_owner: list
    posts: np.ndarray
    post_owner: list
    concave_wedge: np.ndarray | None = None
    convex_wedge: np.ndarray | None = None

    def __post_init__(self):
        seg = np.asarray(self.segments, float).reshape(-1, 4)
        object.__setattr__(self, "segments", seg)
        object.__setattr__(self, "seg_specular", np.asarray(self.seg_specular, bool).reshape(-1))
        object.__setattr__(self, "concave", np.asarray(self.concave, float).reshape(-1, 2))
        object.__setattr__(self, "convex", np.asarray(self.convex, float).reshape(-1, 2))
        object.__setattr__(self, "posts", np.asarray(self.posts, float).reshape(-1, 3))
        n, m, k, p = len(seg), len(self.concave), len(self.convex), len(self.posts)
        for name, arr, cnt in (("seg_specular", self.seg_specular, n), ("seg_owner", self.seg_owner, n),
                               ("concave_owner", self.concave_owner, m), ("convex_owner", self.convex_owner, k),
                               ("post_owner", self.post_owner, p)):
            if len(arr) != cnt:
                raise ValueError(f"SonarScene: {name} has {len(arr)} entries, expected {cnt}")
        d = seg[:, 2:] - seg[:, :2]
        L = _norm(d)
        if n and not np.all(L > _EPS):
            raise ValueError(f"SonarScene: zero-length segment {self.seg_owner[int(np.argmin(L))]!r}")
        if self.concave_wedge is None or len(self.concave_wedge) != m:
            object.__setattr__(self, "concave_wedge", self._derive_concave_wedges())
        else:
            object.__setattr__(self, "concave_wedge", np.asarray(self.concave_wedge, float).reshape(-1, 2, 2))
        if self.convex_wedge is not None:
            cw = np.asarray(self.convex_wedge, float).reshape(-1, 2, 2)
            object.__setattr__(self, "convex_wedge", cw if len(cw) == k else None)

    @classmethod
    def from_world(cls, world) -> "SonarScene":
        """Take the geometry arrays of a ``mobi_sim.world.World`` (or any object with those fields)."""
        cw = getattr(world, "concave_wedge", None)
        vw = getattr(world, "convex_wedge", None)
        return cls(segments=world.segments, seg_specular=world.seg_specular, seg_owner=list(world.seg_owner),
                   concave=world.concave, concave_owner=list(world.concave_owner),
                   convex=world.convex, convex_owner=list(world.convex_owner),
                   posts=world.posts, post_owner=list(world.post_owner),
                   concave_wedge=None if cw is None or len(cw) != len(world.concave) else cw,
                   convex_wedge=None if vw is None or len(vw) != len(world.convex) else vw)

    def _derive_concave_wedges(self) -> np.ndarray:
        """For hand-built scenes: the two faces ending at each concave vertex, ordered so that the
        narrower (< 180 deg) side runs counter-clockwise from d_a to d_b; NaN when not two faces."""
        out = np.full((len(self.concave), 2, 2), np.nan)
        a, b = self.segments[:, :2], self.segments[:, 2:]
        for i, v in enumerate(self.concave):
            rays = [(b[k] - a[k]) for k in np.nonzero(_norm(a - v) < 1e-7)[0]]
            rays += [(a[k] - b[k]) for k in np.nonzero(_norm(b - v) < 1e-7)[0]]
            if len(rays) != 2:
                continue
            r0, r1 = (r / np.hypot(*r) for r in rays)
            out[i] = (r0, r1) if _cross(r0, r1) > 0 else (r1, r0)
        return out

    def geometry(self):
        """Cached face arrays: A (N, 2), D (N, 2) = B - A, L2 (N,) = |D|^2, n (N, 2) unit normals."""
        g = self.__dict__.get("_geom")
        if g is None:
            A = self.segments[:, :2]
            D = self.segments[:, 2:] - A
            L2 = _dot(D, D)
            n = np.column_stack([-D[:, 1], D[:, 0]]) / np.sqrt(np.maximum(L2, _EPS))[:, None]
            g = (A, D, L2, n)
            object.__setattr__(self, "_geom", g)
        return g


@dataclass(frozen=True)
class SonarRing:
    """The ring's geometry from robot.yaml ``sonar``: sensor k at ``angles[k]`` in base_link on a
    circle of ``mount_radius``, axis radial. ``half_angle`` = field_of_view / 2 [rad]."""

    angles: np.ndarray
    mount_radius: float
    half_angle: float
    min_range: float
    max_range: float
    rate_per_sensor: float

    @classmethod
    def from_robot(cls, robot: dict) -> "SonarRing":
        s = robot["sonar"]
        n = int(s["count"])
        ang = np.array([float(s["first_angle"]) + 2 * math.pi * k / n for k in range(n)])
        return cls(angles=ang, mount_radius=float(s["mount_radius"]), half_angle=0.5 * float(s["field_of_view"]),
                   min_range=float(s["min_range"]), max_range=float(s["max_range"]),
                   rate_per_sensor=float(s.get("rate_per_sensor", 10.0)))

    @property
    def count(self) -> int:
        return len(self.angles)

    def sensor_poses(self, body_pose, sensors: Sequence[int] | None = None):
        """Sensor positions (B, 2) and axis angles (B,) in map for base_link ``body_pose`` (x, y, yaw):
        S_k = p + R(yaw) m (cos a_k, sin a_k), theta_k = yaw + a_k."""
        x, y, yaw = (float(v) for v in body_pose)
        idx = np.arange(self.count) if sensors is None else np.asarray(sensors, int)
        th = yaw + self.angles[idx]
        S = np.column_stack([x + self.mount_radius * np.cos(th), y + self.mount_radius * np.sin(th)])
        return S, th


@dataclass
class SonarReading:
    """One firing: ``range`` as published (REP-117), and its truth label.

    mechanism in MECHANISMS; owner: the surface that returned the echo (the second surface for a
    multipath echo); via: the mirror face of a multipath echo, or ``sonar_j`` for crosstalk;
    true_range [m] (inf when none); hit (2,) the true echo point in map (NaN when none);
    strength: amplitude of the winning echo (after fading)."""

    sensor: int
    range: float
    true_range: float
    mechanism: str
    owner: str
    via: str
    hit: np.ndarray
    strength: float
    origin: np.ndarray
    axis: float

    def as_dict(self) -> dict:
        """Compact JSON-ready dict (non-finite numbers as the strings 'inf' / '-inf' / 'nan')."""
        def num(v):
            v = float(v)
            return round(v, 6) if math.isfinite(v) else str(v)
        return {"sensor": self.sensor, "range": num(self.range), "true_range": num(self.true_range),
                "mechanism": self.mechanism, "owner": self.owner, "via": self.via,
                "hit": [num(self.hit[0]), num(self.hit[1])], "strength": num(self.strength),
                "origin": [num(self.origin[0]), num(self.origin[1])], "axis": num(self.axis)}


def _interval(c0, c1):
    """{u : c0 + u c1 >= 0} as [lo, hi] (elementwise, unbounded = +-inf)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        root = -c0 / c1
    par_out = (np.abs(c1) <= _EPS) & ~(c0 >= 0)          # parallel and outside: empty
    lo = np.where(c1 > _EPS, root, -np.inf)
    lo[par_out] = np.inf
    hi = np.where(c1 < -_EPS, root, np.inf)
    hi[par_out] = -np.inf
    return lo, hi


class SonarModel:
    """The echo physics for one scene and one ring. ``fire(body_pose, sensors, rng)`` fires the
    listed sensors together (crosstalk between them when enabled); ``fire_at(S, theta, rng)``
    fires free-standing sensors at positions S (B, 2) with axes theta (B,)."""

    def __init__(self, scene: SonarScene, ring: SonarRing, settings: SonarModelSettings | None = None):
        self.scene = scene
        self.ring = ring
        self.s = settings or SonarModelSettings()
        sc = scene
        nan2 = np.full((0, 2), np.nan)
        cw = sc.concave_wedge if len(sc.concave) else np.zeros((0, 2, 2))
        vw = sc.convex_wedge if sc.convex_wedge is not None else np.full((len(sc.convex), 2, 2), np.nan)
        kind = np.concatenate([np.full(len(sc.concave), _DIHEDRAL), np.full(len(sc.convex), _EDGE),
                               np.full(len(sc.posts), _POST)]).astype(int)
        Tp = np.concatenate([sc.concave, sc.convex, sc.posts[:, :2]]).reshape(-1, 2)
        da = np.concatenate([cw[:, 0].reshape(-1, 2), vw[:, 0].reshape(-1, 2), np.full((len(sc.posts), 2), np.nan), nan2])
        db = np.concatenate([cw[:, 1].reshape(-1, 2), vw[:, 1].reshape(-1, 2), np.full((len(sc.posts), 2), np.nan), nan2])
        prad = np.concatenate([np.zeros(len(sc.concave) + len(sc.convex)), sc.posts[:, 2]])
        tidx = np.concatenate([np.arange(len(sc.concave)), np.arange(len(sc.convex)), np.arange(len(sc.posts))]).astype(int)
        self._points = (kind, Tp, da, db, prad, tidx)
        # edges and posts switched off by a zero reflectivity never become candidates
        self._point_on = ((kind == _DIHEDRAL) | ((kind == _EDGE) & (self.s.rho_edge > 0))
                          | ((kind == _POST) & (self.s.rho_post > 0)))[None]
        self._mirror_pairs = self._static_mirror_pairs()
        #: drop faces hidden behind one other face before the mirror and diffuse stages (same result)
        self.cull_hidden = True
        self.cull_above = 20      # faces per cone (on average) above which the cull pays off
        mj, mt = self._mirror_pairs
        A, D, L2, n = sc.geometry()
        Nf = len(A)
        isp = mt < Nf
        ti = np.where(isp, mt, 0) if Nf else mt
        vi = np.where(isp, 0, mt - Nf)
        Vc = sc.concave[vi] if len(sc.concave) else np.full((len(mt), 2), np.nan)
        Wc = sc.concave_wedge[vi] if len(sc.concave) else np.full((len(mt), 2, 2), np.nan)
        rho_plane = np.where(sc.seg_specular, self.s.rho_specular_plane, self.s.rho_rough_plane)
        self._mp_const = (np.column_stack([A[mj], n[mj], D[mj], L2[mj], A[ti], D[ti], L2[ti], Vc, Wc[:, 0], Wc[:, 1],
                                           isp.astype(float), np.where(isp, rho_plane[ti], self.s.rho_dihedral)])
                          if len(mj) else np.zeros((0, 20)))
        self._mp_cols = [np.ascontiguousarray(self._mp_const[:, i]) for i in range(20)]
        self._face_cols = tuple(np.ascontiguousarray(x) for x in (A[:, 0], A[:, 1], D[:, 0], D[:, 1], n[:, 0], n[:, 1]))
        self._diffuse_t = np.linspace(0.0, 1.0, int(self.s.diffuse_samples))
        kind, Tp, da, db, prad, tidx = self._points
        self._point_cols = tuple(np.ascontiguousarray(x) for x in (
            Tp[:, 0], Tp[:, 1], da[:, 0], da[:, 1], db[:, 0], db[:, 1], kind == _POST, kind == _DIHEDRAL,
            kind == _EDGE, np.isnan(da[:, 0])))

    def _static_mirror_pairs(self):
        """(mirror j, target t) pairs that some sensor position could use for a double bounce,
        independent of the sensor: t < N a face i whose normal slab (the strip its perpendiculars
        sweep) crosses face j, t = N + m a dihedral whose free-space wedge reaches face j."""
        sc = self.scene
        A, D, L2, n = sc.geometry()
        N = len(A)
        if N == 0:
            return np.zeros(0, int), np.zeros(0, int)
        d = D / np.sqrt(L2)[:, None]
        spec = np.nonzero(sc.seg_specular)[0]
        js, ts = [], []
        # faces: project mirror j's ends on face i's direction; overlap with [0, L_i] and not along n_i
        p0 = np.einsum("jik,ik->ji", A[spec][:, None] - A[None], d)            # (Js, N)
        p1 = np.einsum("jik,ik->ji", (A + D)[spec][:, None] - A[None], d)
        Li = np.sqrt(L2)[None]
        overlap = (np.maximum(p0, p1) >= -1e-9) & (np.minimum(p0, p1) <= Li + 1e-9)
        transverse = np.abs(d[spec] @ d.T) > 1e-9                              # j not parallel to n_i
        ok = overlap & transverse & (spec[:, None] != np.arange(N)[None])
        jj, ii = np.nonzero(ok)
        js.append(spec[jj])
        ts.append(ii)
        M = len(sc.concave)
        if M:
            # dihedral m: the mirror face must meet its free-space wedge (d_a -> d_b counter-clockwise)
            V = sc.concave
            da, db = sc.concave_wedge[:, 0], sc.concave_wedge[:, 1]
            a_rel = A[spec][:, None] - V[None]                                  # (Js, M, 2)
            Dd = D[spec][:, None]
            lo1, hi1 = _interval(_cross(da[None], a_rel), _cross(da[None], Dd))
            lo2, hi2 = _interval(_cross(a_rel, db[None]), _cross(Dd, db[None]))
            qlo = np.maximum(0, np.maximum(lo1, lo2))
            qhi = np.minimum(1, np.minimum(hi1, hi2))
            meet = qlo <= qhi
            meet |= np.isnan(da[None, :, 0])
            jj, mm = np.nonzero(meet)
            # drop pairs where one face hides the whole wedge part of the mirror from the vertex
            if len(jj):
                ql = np.where(np.isfinite(qlo[jj, mm]), np.clip(qlo[jj, mm], 0, 1), 0.0)
                qh = np.where(np.isfinite(qhi[jj, mm]), np.clip(qhi[jj, mm], 0, 1), 1.0)
                Aj, Dj = A[spec][jj], D[spec][jj]
                Vm = V[mm]
                hidden = np.ones(len(jj), bool)
                qp = A[None] - Vm[:, None]                                      # (P, N, 2)
                c_qd = _cross(qp, D[None])
                with np.errstate(divide="ignore", invalid="ignore"):
                    for q in (ql, qh):
                        r = (Aj + q[:, None] * Dj - Vm)[:, None]                # (P, 1, 2)
                        den = _cross(r, D[None])
                        tt = c_qd / den
                        uu = _cross(qp, r) / den
                        hit = (tt > 1e-6) & (tt < 1 - 1e-6) & (uu > 1e-9) & (uu < 1 - 1e-9)
                        hidden_k = hit if q is ql else hidden_k & hit
                hidden = hidden_k.any(1)
                jj, mm = jj[~hidden], mm[~hidden]
            js.append(spec[jj])
            ts.append(N + mm)
        return np.concatenate(js).astype(int), np.concatenate(ts).astype(int)

    def fire(self, body_pose, sensors: Sequence[int], rng: np.random.Generator,
             simultaneous: bool = True) -> list[SonarReading]:
        S, th = self.ring.sensor_poses(body_pose, sensors)
        group = np.zeros(len(S), int) if simultaneous else np.arange(len(S))
        return self.fire_at(S, th, rng, group=group, sensor_ids=sensors)

    def fire_many(self, shots: Sequence[tuple], rng: np.random.Generator) -> list[list[SonarReading]]:
        """Several firing slots in one evaluation: ``shots`` = [(body_pose, sensors)], each slot's
        sensors fired together at its own body pose (crosstalk only within a slot). Returns one
        list of readings per shot, as ``fire(pose, sensors, rng)`` would for each (the same physics;
        only the order of the random draws differs). One call over all slots costs about as much as
        one slot alone: the work is in numpy calls, not in the size of their arrays."""
        if not shots:
            return []
        Ss, ths, groups, ids, lens = [], [], [], [], []
        for k, (pose, sensors) in enumerate(shots):
            S, th = self.ring.sensor_poses(pose, sensors)
            Ss.append(S)
            ths.append(th)
            groups.append(np.full(len(S), k))
            ids.extend(int(i) for i in sensors)
            lens.append(len(S))
        flat = self.fire_at(np.concatenate(Ss), np.concatenate(ths), rng, group=np.concatenate(groups),
                            sensor_ids=ids)
        out, o = [], 0
        for n in lens:
            out.append(flat[o:o + n])
            o += n
        return out

    # ------------------------------------------------------------------------------------------
    def _gain(self, alpha):
        return beam_gain(alpha, self.ring.half_angle, self.s.beam_falloff)

    def _off_axis(self, u, v):
        """Angle [rad] between unit axis u (..., 2) and vector v (..., 2)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            c = _dot(u, v) / _norm(v)
        return np.arccos(np.clip(c, -1.0, 1.0))

    def candidates(self, S: np.ndarray, th: np.ndarray, group: np.ndarray | None = None) -> dict:
        """Every candidate echo of the sensors at S (B, 2), axes th (B,), before occlusion and
        threshold. Returns flat arrays: b (C,), r (C,), s (C,), mech (C,), idx (C,), via (C,),
        hit (C, 2), legs (C, 2, 4) (second leg NaN for one-leg paths)."""
        sc, st = self.scene, self.s
        h = self.ring.half_angle
        S = np.asarray(S, float).reshape(-1, 2)
        th = np.asarray(th, float).reshape(-1)
        B = len(S)
        ang = np.concatenate([th, th - h, th + h])
        cs = np.column_stack([np.cos(ang), np.sin(ang)])
        u, dlo, dhi = cs[:B], cs[B:2 * B], cs[2 * B:]        # axes and the cone's two edges (B, 2)
        A, D, L2, n = sc.geometry()
        N = len(A)
        rho_plane = np.where(sc.seg_specular, st.rho_specular_plane, st.rho_rough_plane)
        parts = []

        def add(b, r, s, mech, idx, via, hit, leg1, leg2=None):
            # raw pieces only; one concatenation per column at the end (via None: -1, leg2 None: NaN)
            if len(b):
                parts.append((b, r, s, mech, idx, via, hit, leg1, leg2))

        Sb = S[:, None, :]                                  # (B, 1, 2)
        if N:
            Ax, Ay, Dx, Dy, nx, ny = self._face_cols
            Sx, Sy = S[:, 0:1], S[:, 1:2]                   # (B, 1)
            # wedge clip of each face: u-interval of the face inside each cone (B, N)
            ASx, ASy = Ax - Sx, Ay - Sy                     # (B, N) sensor -> face start
            lox, loy, hix, hiy = dlo[:, 0:1], dlo[:, 1:2], dhi[:, 0:1], dhi[:, 1:2]
            lo1, hi1 = _interval(lox * ASy - loy * ASx, lox * Dy - loy * Dx)
            lo2, hi2 = _interval(ASx * hiy - ASy * hix, Dx * hiy - Dy * hix)
            ulo = np.maximum(0.0, np.maximum(lo1, lo2))
            uhi = np.minimum(1.0, np.minimum(hi1, hi2))
            in_cone = ulo <= uhi
            # many faces in the cones (looking down a hall past offices): first drop the hidden ones
            if (self.cull_hidden and (st.multipath or st.rho_diffuse > 0)
                    and int(in_cone.sum()) > self.cull_above * B):
                in_cone &= ~self._hidden(S, ulo, uhi, in_cone)
            # --- plane: perpendicular foot
            uf = ((-ASx) * Dx + (-ASy) * Dy) / L2
            Fx, Fy = Ax + uf * Dx, Ay + uf * Dy
            vx, vy = Fx - Sx, Fy - Sy
            r = np.sqrt(vx ** 2 + vy ** 2)
            with np.errstate(invalid="ignore", divide="ignore"):
                c = (u[:, 0:1] * vx + u[:, 1:2] * vy) / r
            a = np.arccos(np.clip(c, -1.0, 1.0))
            ok = (uf >= -_EPS) & (uf <= 1 + _EPS) & (r > _EPS) & (a <= h * (1 + 1e-9))
            bi, si = np.nonzero(ok)
            if len(bi):
                s_ = rho_plane[si] * self._gain(a[bi, si]) * st.ref_range / r[bi, si]
                Fk = np.column_stack([Fx[bi, si], Fy[bi, si]])
                add(bi, r[bi, si], s_, _PLANE, si, None, Fk, np.concatenate([S[bi], Fk], 1))
            # --- diffuse: rough faces, sampled inside the cone
            rough = (~sc.seg_specular)[None] & in_cone & (st.rho_diffuse > 0)
            bi, si = np.nonzero(rough)
            if len(bi):
                K = int(st.diffuse_samples)
                t = self._diffuse_t
                us = ulo[bi, si, None] + (uhi - ulo)[bi, si, None] * t[None]
                us = np.concatenate([us, np.clip(uf[bi, si], ulo[bi, si], uhi[bi, si])[:, None]], 1)
                Px = Ax[si, None] + us * Dx[si, None]               # (R, K+1)
                Py = Ay[si, None] + us * Dy[si, None]
                vx, vy = Px - S[bi, 0:1], Py - S[bi, 1:2]
                r = np.sqrt(vx ** 2 + vy ** 2)
                with np.errstate(invalid="ignore", divide="ignore"):
                    c = (u[bi, 0:1] * vx + u[bi, 1:2] * vy) / r
                a = np.minimum(np.arccos(np.clip(c, -1.0, 1.0)), h)
                rs = np.maximum(r, _EPS)
                cosb = np.abs(nx[si, None] * vx + ny[si, None] * vy) / rs
                s_ = st.rho_diffuse * cosb * self._gain(a) * (st.ref_range / rs) ** 2
                bb = np.repeat(bi, K + 1)
                ii = np.repeat(si, K + 1)
                P = np.column_stack([Px.reshape(-1), Py.reshape(-1)])
                add(bb, r, s_, _DIFFUSE, ii, None, P,
                    np.concatenate([np.repeat(S[bi], K + 1, 0), P], 1))
        # --- point targets: dihedrals, convex edges, round posts, in one pass
        kind, Tp, da, db, prad, tidx = self._points
        if len(Tp):
            Tx, Ty, dax, day, dbx, dby, is_post, is_dih, is_edge, no_wedge = self._point_cols
            wx, wy = Tx - S[:, 0:1], Ty - S[:, 1:2]              # (B, T) sensor -> point (post: centre)
            dc = np.sqrt(wx ** 2 + wy ** 2)
            r = np.where(is_post, dc - prad, dc)
            with np.errstate(invalid="ignore", divide="ignore"):
                c = (u[:, 0:1] * wx + u[:, 1:2] * wy) / dc
            a = np.arccos(np.clip(c, -1.0, 1.0))
            bx, by = -wx, -wy
            c1 = dax * by - day * bx
            c2 = bx * dby - by * dbx
            inside = no_wedge | ((c1 >= -_EPS) & (c2 >= -_EPS))                     # dihedral aperture
            outside = no_wedge | ~(((dbx * by - dby * bx) > _EPS) & ((bx * day - by * dax) > _EPS))
            ap = np.where(is_dih, inside, np.where(is_edge, outside, True))
            ok = (a <= h * (1 + 1e-9)) & ap & (r > _EPS) & self._point_on
            bi, ti = np.nonzero(ok)
            if len(bi):
                rr, aa, kk = r[bi, ti], a[bi, ti], kind[ti]
                g = self._gain(aa)
                s_ = np.where(kk == _DIHEDRAL, st.rho_dihedral * st.ref_range / rr,
                              np.where(kk == _EDGE, st.rho_edge * (st.ref_range / rr) ** 2,
                                       st.rho_post * np.sqrt(prad[ti] / (2 * rr)) * st.ref_range / rr)) * g
                fk = prad[ti] / dc[bi, ti]
                hit = np.column_stack([Tx[ti] - fk * wx[bi, ti], Ty[ti] - fk * wy[bi, ti]])
                for mech in (_DIHEDRAL, _EDGE, _POST):
                    sel = kk == mech
                    if sel.any():
                        add(bi[sel], rr[sel], s_[sel], mech, tidx[ti[sel]], None, hit[sel],
                            np.concatenate([S[bi[sel]], hit[sel]], 1))
        # --- multipath: mirror j (specular, inside the cone), then face i at normal incidence or a dihedral
        mp_j, mp_t = self._mirror_pairs
        if N and st.multipath and len(mp_j):
            active = in_cone & sc.seg_specular[None]                 # (B, N) mirrors seen by each cone
            bq, pq = np.nonzero(active[:, mp_j])
            if len(bq):
                self._multipath(S, u, h, bq, pq, ulo, uhi, N, add)
        # --- crosstalk between sensors fired together
        if N and st.crosstalk and group is not None and B > 1:
            g = np.asarray(group).reshape(-1)
            src, rcv = np.nonzero((g[:, None] == g[None, :]) & ~np.eye(B, dtype=bool))
            if len(src):
                self._crosstalk(S, u, h, src, rcv, rho_plane, add)
        if not parts:
            z = np.zeros(0)
            return {"b": z.astype(int), "r": z, "s": z, "mech": z.astype(int), "idx": z.astype(int),
                    "via": z.astype(int), "hit": np.zeros((0, 2)), "legs": np.zeros((0, 2, 4))}
        lens = [len(p[0]) for p in parts]
        C = sum(lens)
        legs = np.full((C, 2, 4), np.nan)
        legs[:, 0] = np.concatenate([p[7] for p in parts])
        via = np.full(C, -1, dtype=np.int64)
        o = 0
        for p, m in zip(parts, lens):
            if p[5] is not None:
                via[o:o + m] = p[5]
            if p[8] is not None:
                legs[o:o + m, 1] = p[8]
            o += m
        return {"b": np.concatenate([p[0] for p in parts]), "r": np.concatenate([p[1].reshape(-1) for p in parts]),
                "s": np.concatenate([p[2].reshape(-1) for p in parts]),
                "mech": np.repeat(np.array([p[3] for p in parts], dtype=np.int64), lens),
                "idx": np.concatenate([p[4] for p in parts]), "via": via,
                "hit": np.concatenate([p[6] for p in parts]), "legs": legs}

    def _multipath(self, S, u, h, bq, pq, ulo, uhi, N, add) -> None:
        """Multipath candidates of the (sensor bq, mirror pair pq) combinations (see ``candidates``),
        component-wise on 1-D arrays, dropping each pair at the first test it fails."""
        st = self.s
        K = self._mp_cols
        Sx, Sy = S[bq, 0], S[bq, 1]
        Ajx, Ajy, njx, njy = K[0][pq], K[1][pq], K[2][pq], K[3][pq]
        sside = (Sx - Ajx) * njx + (Sy - Ajy) * njy            # signed distance of S to the mirror line
        Spx = Sx - 2 * sside * njx                             # image source
        Spy = Sy - 2 * sside * njy
        isp = K[18][pq] > 0.5
        # target reachable from the image source: face foot on the face / dihedral wedge open to it
        ok = np.zeros(len(pq), bool)
        kp = np.nonzero(isp)[0]
        if len(kp):
            pp = pq[kp]
            uf2 = ((Spx[kp] - K[7][pp]) * K[9][pp] + (Spy[kp] - K[8][pp]) * K[10][pp]) / K[11][pp]
            ok[kp] = (uf2 >= -_EPS) & (uf2 <= 1 + _EPS)
        kv = np.nonzero(~isp)[0]
        if len(kv):
            pv = pq[kv]
            bx, by = Spx[kv] - K[12][pv], Spy[kv] - K[13][pv]
            dax, day, dbx, dby = K[14][pv], K[15][pv], K[16][pv], K[17][pv]
            ok[kv] = np.isnan(dax) | (((dax * by - day * bx) >= -_EPS) & ((bx * dby - by * dbx) >= -_EPS))
        k0 = np.nonzero(ok)[0]
        if not len(k0):
            return
        bq, pq, Sx, Sy, Spx, Spy, sside = bq[k0], pq[k0], Sx[k0], Sy[k0], Spx[k0], Spy[k0], sside[k0]
        Ajx, Ajy, njx, njy, isp = Ajx[k0], Ajy[k0], njx[k0], njy[k0], isp[k0]
        Atx, Aty, Dtx, Dty, L2t = K[7][pq], K[8][pq], K[9][pq], K[10][pq], K[11][pq]
        uf2 = ((Spx - Atx) * Dtx + (Spy - Aty) * Dty) / L2t
        Tx = np.where(isp, Atx + uf2 * Dtx, K[12][pq])
        Ty = np.where(isp, Aty + uf2 * Dty, K[13][pq])
        tside = (Tx - Ajx) * njx + (Ty - Ajy) * njy
        ok = (np.sign(tside) == np.sign(sside)) & (np.abs(tside) > 1e-7)
        k1 = np.nonzero(ok)[0]
        if not len(k1):
            return
        bq, pq, Sx, Sy, Spx, Spy, Tx, Ty = bq[k1], pq[k1], Sx[k1], Sy[k1], Spx[k1], Spy[k1], Tx[k1], Ty[k1]
        Ajx, Ajy, njx, njy, isp = Ajx[k1], Ajy[k1], njx[k1], njy[k1], isp[k1]
        vx, vy = Tx - Spx, Ty - Spy
        j = self._mirror_pairs[0][pq]
        with np.errstate(divide="ignore", invalid="ignore"):
            tq = ((Ajx - Spx) * njx + (Ajy - Spy) * njy) / (vx * njx + vy * njy)
            Qx = Spx + tq * vx
            Qy = Spy + tq * vy
            uq = ((Qx - Ajx) * K[4][pq] + (Qy - Ajy) * K[5][pq]) / K[6][pq]
            ok = (tq > 0) & (tq < 1) & (uq >= ulo[bq, j] - 1e-9) & (uq <= uhi[bq, j] + 1e-9)
        k = np.nonzero(ok)[0]
        if not len(k):
            return
        wx, wy = Qx[k] - Sx[k], Qy[k] - Sy[k]
        ub = u[bq[k]]
        with np.errstate(invalid="ignore", divide="ignore"):
            c = (ub[:, 0] * wx + ub[:, 1] * wy) / np.sqrt(wx ** 2 + wy ** 2)
        aa = np.arccos(np.clip(c, -1.0, 1.0))
        sel = aa <= h * (1 + 1e-9)
        k, aa = k[sel], aa[sel]
        if not len(k):
            return
        r = np.sqrt(vx[k] ** 2 + vy[k] ** 2)
        pk = pq[k]
        s_ = st.rho_mirror * K[19][pk] * self._gain(aa) * st.ref_range / r
        tt = self._mirror_pairs[1][pk]
        idx = np.where(isp[k], tt, -1 - (tt - N))
        Sk = np.column_stack([Sx[k], Sy[k]])
        Qk = np.column_stack([Qx[k], Qy[k]])
        Tk = np.column_stack([Tx[k], Ty[k]])
        add(bq[k], r, s_, _MULTI, idx, j[k], Tk, np.concatenate([Sk, Qk], 1), np.concatenate([Qk, Tk], 1))

    def _crosstalk(self, S, u, h, src, rcv, rho_plane, add) -> None:
        """Crosstalk candidates of the (source src, receiver rcv) sensor pairs (see ``candidates``),
        component-wise, dropping each (pair, face) at the first test it fails."""
        st = self.s
        A, D, L2, n = self.scene.geometry()
        Ax, Ay, nx, ny = A[:, 0], A[:, 1], n[:, 0], n[:, 1]
        Ssx, Ssy, Srx, Sry = S[src, 0][:, None], S[src, 1][:, None], S[rcv, 0][:, None], S[rcv, 1][:, None]
        d_s = (Ssx - Ax) * nx + (Ssy - Ay) * ny                 # (X, N)
        d_r = (Srx - Ax) * nx + (Sry - Ay) * ny
        Spx = Ssx - 2 * d_s * nx
        Spy = Ssy - 2 * d_s * ny
        with np.errstate(divide="ignore", invalid="ignore"):
            tq = d_s / np.where(np.abs(d_s + d_r) > _EPS, d_s + d_r, np.nan)   # along S_src' -> S_rcv
            Qx = Spx + tq * (Srx - Spx)
            Qy = Spy + tq * (Sry - Spy)
            uq = ((Qx - Ax) * D[:, 0] + (Qy - Ay) * D[:, 1]) / L2
        xi, ii = np.nonzero((np.sign(d_s) == np.sign(d_r)) & (np.abs(d_s) > _EPS) & (uq >= -_EPS) & (uq <= 1 + _EPS))
        if not len(xi):
            return
        Qx, Qy, Spx, Spy = Qx[xi, ii], Qy[xi, ii], Spx[xi, ii], Spy[xi, ii]
        Ssx, Ssy, Srx, Sry = Ssx[xi, 0], Ssy[xi, 0], Srx[xi, 0], Sry[xi, 0]
        k = np.arange(len(xi))
        us, ur = u[src[xi[k]]], u[rcv[xi[k]]]
        wsx, wsy = Qx[k] - Ssx[k], Qy[k] - Ssy[k]
        wrx, wry = Qx[k] - Srx[k], Qy[k] - Sry[k]
        with np.errstate(invalid="ignore", divide="ignore"):
            a_s = np.arccos(np.clip((us[:, 0] * wsx + us[:, 1] * wsy) / np.sqrt(wsx ** 2 + wsy ** 2), -1.0, 1.0))
            a_r = np.arccos(np.clip((ur[:, 0] * wrx + ur[:, 1] * wry) / np.sqrt(wrx ** 2 + wry ** 2), -1.0, 1.0))
        sel = (a_s <= h * (1 + 1e-9)) & (a_r <= h * (1 + 1e-9))
        k, a_s, a_r = k[sel], a_s[sel], a_r[sel]
        if not len(k):
            return
        xk, ik = xi[k], ii[k]
        r = 0.5 * np.sqrt((Srx[k] - Spx[k]) ** 2 + (Sry[k] - Spy[k]) ** 2)
        s_ = rho_plane[ik] * np.exp(-st.beam_falloff * (a_s ** 2 + a_r ** 2) / (2 * h * h)) * st.ref_range / r
        Ss = np.column_stack([Ssx[k], Ssy[k]])
        Sr = np.column_stack([Srx[k], Sry[k]])
        Qk = np.column_stack([Qx[k], Qy[k]])
        add(rcv[xk], r, s_, _CROSS, ik, src[xk], Qk, np.concatenate([Ss, Qk], 1), np.concatenate([Qk, Sr], 1))

    def _hidden(self, S, ulo, uhi, in_cone) -> np.ndarray:
        """(B, N) True where the part [ulo, uhi] of face j inside cone b is entirely hidden from the
        sensor by one other face: a segment that crosses both sides S-P_lo and S-P_hi of the triangle
        (S, P_lo, P_hi) strictly between their ends separates S from the whole side P_lo-P_hi.
        Conservative (never hides a visible part); used to drop mirrors and rough faces early."""
        A, D, _, _ = self.scene.geometry()
        lo = np.where(in_cone, ulo, 0.0)
        hi = np.where(in_cone, uhi, 0.0)
        Sb = S[:, None, None, :]
        r_lo = (A + lo[..., None] * D)[:, :, None, :] - Sb          # (B, N, 1, 2) legs to the part's ends
        r_hi = (A + hi[..., None] * D)[:, :, None, :] - Sb
        qp = A[None, None] - Sb                                      # (B, 1, N, 2) to the occluders
        Dk = D[None, None]
        c_qd = _cross(qp, Dk)
        with np.errstate(divide="ignore", invalid="ignore"):
            out = np.zeros(in_cone.shape, bool)
            hit = None
            for r in (r_lo, r_hi):
                den = _cross(r, Dk)                                  # (B, N, N)
                tt = c_qd / den
                uu = _cross(qp, r) / den
                h_ = (tt > 1e-6) & (tt < 1 - 1e-6) & (uu > 1e-9) & (uu < 1 - 1e-9)
                hit = h_ if hit is None else hit & h_
            out = hit.any(2) & in_cone
        return out

    def blocked(self, legs: np.ndarray) -> np.ndarray:
        """(C,) True where any leg of a path (C, 2, 4) crosses a face or round post strictly
        between its ends (NaN legs never block)."""
        C = len(legs)
        if C == 0:
            return np.zeros(0, bool)
        L = legs.reshape(-1, 4)
        out_all = np.zeros(len(L), bool)
        real = np.nonzero(~np.isnan(L[:, 0]))[0]          # NaN legs (one-leg paths) never block
        L = L[real]
        P0, P1 = L[:, :2], L[:, 2:]
        r = P1 - P0
        lr = _norm(r)
        out = np.zeros(len(L), bool)
        A, D, _, _ = self.scene.geometry()
        with np.errstate(invalid="ignore", divide="ignore"):
            if len(A):
                den = _cross(r[:, None], D[None])                  # (L, N)
                qp = A[None] - P0[:, None]
                t = _cross(qp, D[None]) / den
                uu = _cross(qp, r[:, None]) / den
                dt = (1e-7 / lr)[:, None]
                hit = (np.abs(den) > 1e-12) & (t > dt) & (t < 1 - dt) & (uu >= -1e-9) & (uu <= 1 + 1e-9)
                out |= hit.any(1)
            if len(self.scene.posts):
                C_, c = self.scene.posts[:, :2], self.scene.posts[:, 2]
                tt = np.clip(_dot(C_[None] - P0[:, None], r[:, None]) / (lr ** 2)[:, None], 0, 1)
                near = P0[:, None] + tt[..., None] * r[:, None]
                out |= (_norm(near - C_[None]) < c[None] - 1e-7).any(1)
        out_all[real] = out
        return out_all.reshape(C, 2).any(1)

    def fire_at(self, S, th, rng: np.random.Generator, group=None,
                sensor_ids: Sequence[int] | None = None) -> list[SonarReading]:
        """Fire sensors at S (B, 2) [m] with axes th (B,) [rad]; ``group`` (B,) ids of sensors
        fired in the same slot (crosstalk among equal ids), None for independent firings;
        ``sensor_ids`` (B,) the ring indices for the labels (default 0..B-1)."""
        st = self.s
        S = np.asarray(S, float).reshape(-1, 2)
        th = np.asarray(th, float).reshape(-1)
        B = len(S)
        ids = list(range(B)) if sensor_ids is None else [int(k) for k in sensor_ids]
        c = self.candidates(S, th, group)
        s = c["s"]
        if st.fading_sigma > 0 and len(s):
            s = s * np.exp(st.fading_sigma * rng.standard_normal(len(s)))
        keep = (s >= st.threshold) & (c["r"] <= self.ring.max_range)
        idx = np.nonzero(keep)[0]
        if len(idx):
            idx = idx[~self.blocked(c["legs"][idx])]
        best = np.full(B, -1)
        if len(idx):
            order = idx[np.lexsort((c["r"][idx], c["b"][idx]))]
            bs, first = np.unique(c["b"][order], return_index=True)
            best[bs] = order[first]
        noise = rng.standard_normal(B)
        out = []
        for k in range(B):
            j = best[k]
            if j < 0:
                out.append(SonarReading(ids[k], math.inf, math.inf, "none", "", "", np.full(2, np.nan), 0.0,
                                        S[k].copy(), float(th[k])))
                continue
            r_true, amp, mech = float(c["r"][j]), float(s[j]), int(c["mech"][j])
            sig = st.noise_rel * (1.0 + st.threshold / amp)
            r_meas = r_true * (1.0 + sig * noise[k])
            if r_true < self.ring.min_range or r_meas < self.ring.min_range:
                r_pub = -math.inf
            elif r_meas > self.ring.max_range:
                r_pub = math.inf
            else:
                r_pub = float(r_meas)
            owner, via = self._labels(mech, int(c["idx"][j]), int(c["via"][j]), ids)
            out.append(SonarReading(ids[k], r_pub, r_true, MECHANISMS[mech], owner, via, c["hit"][j].copy(), amp,
                                    S[k].copy(), float(th[k])))
        return out

    def _labels(self, mech: int, idx: int, via: int, ids: list) -> tuple[str, str]:
        sc = self.scene
        if mech in (_PLANE, _DIFFUSE):
            return sc.seg_owner[idx], ""
        if mech == _DIHEDRAL:
            return sc.concave_owner[idx], ""
        if mech == _EDGE:
            return sc.convex_owner[idx], ""
        if mech == _POST:
            return sc.post_owner[idx], ""
        if mech == _MULTI:
            own = sc.seg_owner[idx] if idx >= 0 else sc.concave_owner[-1 - idx]
            return own, sc.seg_owner[via]
        if mech == _CROSS:
            return sc.seg_owner[idx], f"sonar_{ids[via]}"
        return "", ""


def rotational_scan(model: SonarModel, position, start_yaw: float, steps: int, step_angle: float,
                    readings_per_step: int, rng: np.random.Generator) -> list[dict]:
    """The paper's Fig 7 experiment: the robot turns in place at ``position`` (2,) [m] by
    ``step_angle`` [rad] ``steps`` times from ``start_yaw``; at each step every sensor of the ring
    fires ``readings_per_step`` times, one at a time (no crosstalk). Returns one dict per reading:
    step, repeat, yaw, bearing (axis angle in map, wrapped to [-pi, pi)), and the SonarReading."""
    out = []
    ring = model.ring
    for i in range(steps):
        yaw = start_yaw + i * step_angle
        pose = (float(position[0]), float(position[1]), yaw)
        S, th = ring.sensor_poses(pose)
        for rep in range(readings_per_step):
            reads = model.fire_at(S, th, rng, group=None)
            for k, rd in enumerate(reads):
                out.append({"step": i, "repeat": rep, "yaw": yaw,
                            "bearing": (th[k] + math.pi) % (2 * math.pi) - math.pi, "reading": rd})
    return out


# ----------------------------------------------------------------------------------------------
# reference implementation (plain Python)

def _seg_hit(p0, p1, a, b):
    r = (p1[0] - p0[0], p1[1] - p0[1])
    s = (b[0] - a[0], b[1] - a[1])
    den = r[0] * s[1] - r[1] * s[0]
    if abs(den) <= 1e-12:
        return False
    q = (a[0] - p0[0], a[1] - p0[1])
    t = (q[0] * s[1] - q[1] * s[0]) / den
    u = (q[0] * r[1] - q[1] * r[0]) / den
    dt = 1e-7 / math.hypot(*r)
    return dt < t < 1 - dt and -1e-9 <= u <= 1 + 1e-9


def _blocked(scene, legs):
    for p0, p1 in legs:
        for s in scene.segments:
            if _seg_hit(p0, p1, s[:2], s[2:]):
                return True
        for c in scene.posts:
            r = (p1[0] - p0[0], p1[1] - p0[1])
            L2 = r[0] ** 2 + r[1] ** 2
            t = min(1.0, max(0.0, ((c[0] - p0[0]) * r[0] + (c[1] - p0[1]) * r[1]) / L2))
            if math.hypot(p0[0] + t * r[0] - c[0], p0[1] + t * r[1] - c[1]) < c[2] - 1e-7:
                return True
    return False


def reference_first_echo(scene: SonarScene, ring: SonarRing, st: SonarModelSettings, S, th):
    """Reference implementation: (true range, mechanism) of the first echo above threshold for one
    sensor at S (2,) with axis th, no fading and no noise, written one face / vertex / post at a
    time in plain Python (slow; for validating SonarModel and as the benchmark's baseline).
    Crosstalk is not modelled here (a single sensor)."""
    h = ring.half_angle
    u = (math.cos(th), math.sin(th))

    def off(v):
        n = math.hypot(*v)
        return math.acos(max(-1.0, min(1.0, (u[0] * v[0] + u[1] * v[1]) / n)))

    def gain(a):
        return float(beam_gain(a, h, st.beam_falloff))

    cands = []
    segs = scene.segments
    for i, s in enumerate(segs):
        a, d = s[:2], s[2:] - s[:2]
        L2 = d @ d
        rho = st.rho_specular_plane if scene.seg_specular[i] else st.rho_rough_plane
        uf = ((S - a) @ d) / L2
        F = a + uf * d
        r = math.hypot(*(F - S))
        if -1e-9 <= uf <= 1 + 1e-9 and r > 1e-9 and off(F - S) <= h * (1 + 1e-9):
            cands.append((r, rho * gain(off(F - S)) / r * st.ref_range, "plane", [(S, F)]))
        if not scene.seg_specular[i]:
            # the face part inside the cone, sampled like the model
            def in_cone(x):
                return off(a + x * d - S) <= h

            inside = [k / 200 for k in range(201) if in_cone(k / 200)]
            if inside:
                lo, hi = min(inside), max(inside)
                for edge in ("lo", "hi"):               # refine the cone's edges by bisection
                    x_in = lo if edge == "lo" else hi
                    x_out = x_in - 0.005 if edge == "lo" else x_in + 0.005
                    if not 0.0 <= x_out <= 1.0:
                        continue
                    for _ in range(40):
                        mid = 0.5 * (x_in + x_out)
                        x_in, x_out = (mid, x_out) if in_cone(mid) else (x_in, mid)
                    lo, hi = (x_in, hi) if edge == "lo" else (lo, x_in)
                n = np.array([-d[1], d[0]]) / math.sqrt(L2)
                pts = [lo + (hi - lo) * k / (st.diffuse_samples - 1) for k in range(st.diffuse_samples)]
                pts.append(min(hi, max(lo, uf)))
                for x in pts:
                    P = a + x * d
                    r = math.hypot(*(P - S))
                    cb = abs(n @ (P - S)) / r
                    cands.append((r, st.rho_diffuse * cb * gain(min(h, off(P - S))) * (st.ref_range / r) ** 2,
                                  "diffuse", [(S, P)]))
    for k, V in enumerate(scene.concave):
        r = math.hypot(*(V - S))
        da, db = scene.concave_wedge[k]
        w = S - V
        ok = np.isnan(da[0]) or (da[0] * w[1] - da[1] * w[0] >= -1e-9 and w[0] * db[1] - w[1] * db[0] >= -1e-9)
        if ok and off(V - S) <= h * (1 + 1e-9):
            cands.append((r, st.rho_dihedral * gain(off(V - S)) * st.ref_range / r, "dihedral", [(S, V)]))
    for k, E in enumerate(scene.convex):
        r = math.hypot(*(E - S))
        ok = True
        if scene.convex_wedge is not None:
            da, db = scene.convex_wedge[k]
            w = S - E
            ok = not (db[0] * w[1] - db[1] * w[0] > 1e-9 and w[0] * da[1] - w[1] * da[0] > 1e-9)
        if ok and off(E - S) <= h * (1 + 1e-9):
            cands.append((r, st.rho_edge * gain(off(E - S)) * (st.ref_range / r) ** 2, "edge", [(S, E)]))
    for C in scene.posts:
        dc = math.hypot(*(C[:2] - S))
        if dc > C[2] and off(C[:2] - S) <= h * (1 + 1e-9):
            r = dc - C[2]
            P = C[:2] - C[2] * (C[:2] - S) / dc
            cands.append((r, st.rho_post * gain(off(C[:2] - S)) * math.sqrt(C[2] / (2 * r)) * st.ref_range / r,
                          "post", [(S, P)]))
    for j, m in enumerate(segs):                       # multipath: mirror j then face i or corner
        if not scene.seg_specular[j]:
            continue
        a, d = m[:2], m[2:] - m[:2]
        n = np.array([-d[1], d[0]]) / math.hypot(*d)
        sd = (S - a) @ n
        Sp = S - 2 * sd * n
        targets = []
        for i, s in enumerate(segs):
            if i == j:
                continue
            ai, di = s[:2], s[2:] - s[:2]
            uf = ((Sp - ai) @ di) / (di @ di)
            if -1e-9 <= uf <= 1 + 1e-9:
                rho = st.rho_specular_plane if scene.seg_specular[i] else st.rho_rough_plane
                targets.append((ai + uf * di, rho))
        for k, V in enumerate(scene.concave):
            da, db = scene.concave_wedge[k]
            w = Sp - V
            if np.isnan(da[0]) or (da[0] * w[1] - da[1] * w[0] >= -1e-9 and w[0] * db[1] - w[1] * db[0] >= -1e-9):
                targets.append((V, st.rho_dihedral))
        for T, rho in targets:
            ts = (T - a) @ n
            if not (np.sign(ts) == np.sign(sd) and abs(ts) > 1e-7):
                continue
            v = T - Sp
            tq = ((a - Sp) @ n) / (v @ n)
            if not 0 < tq < 1:
                continue
            Q = Sp + tq * v
            uq = ((Q - a) @ d) / (d @ d)
            if not (-1e-9 <= uq <= 1 + 1e-9) or off(Q - S) > h * (1 + 1e-9):
                continue
            r = math.hypot(*v)
            cands.append((r, st.rho_mirror * rho * gain(off(Q - S)) * st.ref_range / r, "multipath", [(S, Q), (Q, T)]))
    best = (math.inf, "none")
    for r, s, mech, legs in sorted(cands, key=lambda c: c[0]):
        if s >= st.threshold and r <= ring.max_range and not _blocked(scene, legs):
            best = (r, mech)
            break
    return best


def _group_scan(rows: list[dict]) -> list[dict]:
    """Readings of a rotational scan grouped per bearing, in bearing order: bearing, origin (2,),
    axis, readings (list of SonarReading), ranges (n,), label (majority (mechanism, owner, via))."""
    groups: dict[tuple, dict] = {}
    for r in rows:
        g = groups.setdefault((r["step"], r["reading"].sensor), {"bearing": r["bearing"], "readings": []})
        g["readings"].append(r["reading"])
    out = []
    for g in groups.values():
        rd = g["readings"]
        labels = [(x.mechanism, x.owner, x.via) for x in rd]
        g["label"] = max(set(labels), key=labels.count)
        g["ranges"] = np.array([x.range for x in rd])
        g["origin"] = rd[0].origin
        g["axis"] = rd[0].axis
        out.append(g)
    out.sort(key=lambda g: g["bearing"] % (2 * math.pi))
    return out


def wall_of(world, owner: str) -> set:
    """The walls an owner label lies on: door parts ('door_101.panel') map to their door's wall."""
    door_wall = {d["id"]: d["wall"] for d in getattr(world, "doors", [])}
    out = set()
    for part in owner.split("+"):
        if not part:
            continue
        base = part.split(".")[0]
        out.add(door_wall.get(base, base))
    return out


def _runs(flags: list[bool], keys: list) -> list[list[int]]:
    """Maximal circular runs of consecutive indices with flag True and equal key."""
    n = len(flags)
    if all(flags) and len(set(keys)) == 1:
        return [list(range(n))]
    start = next((i for i in range(n) if not (flags[i] and flags[i - 1] and keys[i] == keys[i - 1])), 0)
    runs, cur = [], []
    for j in range(n):
        i = (start + j) % n
        if flags[i] and cur and keys[i] == keys[cur[-1]]:
            cur.append(i)
        else:
            if cur:
                runs.append(cur)
            cur = [i] if flags[i] else []
    if cur:
        runs.append(cur)
    return runs


def scan_phenomena(rows: list[dict], world, noise_rel: float = 0.01) -> dict:
    """Find the paper's Fig 7 phenomena a-f in a rotational scan from its truth labels.

    Returns {"groups": per-bearing groups (see _group_scan), "a".."f": lists of group indices (runs
    for b and f: lists of lists)}:
    a: all-plane bearings within 5 deg of their face's normal, spread <= 3 noise_rel of the range;
    b: runs of >= 4 consecutive bearings of plane echoes off one face (a straight-line run);
    c: multipath bearings whose axis meets the mirror face at grazing incidence (> 15 deg off its
       normal) and whose reading is longer than the mirror face along the axis;
    d: multipath bearings whose mirror and second surface lie on different walls;
    e: bearings within 20 deg of the hall's long axis (down the hall);
    f: runs of >= 3 consecutive bearings of dihedral echoes off one closed door's corner.
    """
    G = _group_scan(rows)
    segs, owners = world.segments, list(world.seg_owner)
    A, D = segs[:, :2], segs[:, 2:] - segs[:, :2]
    nrm = np.column_stack([-D[:, 1], D[:, 0]]) / np.hypot(D[:, 0], D[:, 1])[:, None]

    def normal_off(g, owner):
        ks = [i for i, o in enumerate(owners) if o == owner]
        u = np.array([math.cos(g["axis"]), math.sin(g["axis"])])
        return min(math.acos(min(1.0, abs(float(nrm[k] @ u)))) for k in ks) if ks else math.pi

    def axis_hit(g, owner):
        """Distance along the axis to the nearest face of ``owner`` (inf if the axis misses it)."""
        S = g["origin"]
        u = np.array([math.cos(g["axis"]), math.sin(g["axis"])])
        best = math.inf
        for k in (i for i, o in enumerate(owners) if o == owner):
            den = u[0] * D[k, 1] - u[1] * D[k, 0]
            if abs(den) < 1e-12:
                continue
            q = A[k] - S
            t = (q[0] * D[k, 1] - q[1] * D[k, 0]) / den
            s = (q[0] * u[1] - q[1] * u[0]) / den
            if t > 0 and 0 <= s <= 1:
                best = min(best, t)
        return best

    out = {"groups": G, "a": [], "b": [], "c": [], "d": [], "e": [], "f": []}
    # the walls around the robot: those seen at normal incidence somewhere in the scan
    walls_seen = set()
    for g in G:
        if g["label"][0] == "plane":
            walls_seen |= wall_of(world, g["label"][1])
    for i, g in enumerate(G):
        mech, own, via = g["label"]
        allsame = all((x.mechanism, x.owner) == (mech, own) for x in g["readings"])
        fin = np.isfinite(g["ranges"])
        if mech == "plane" and allsame and fin.all() and normal_off(g, own) <= math.radians(5):
            if g["ranges"].std() <= 3 * noise_rel * g["ranges"].mean():
                out["a"].append(i)
        if mech == "multipath":
            if normal_off(g, via) > math.radians(15) and fin.any() and \
                    np.nanmean(np.where(fin, g["ranges"], np.nan)) > axis_hit(g, via):
                out["c"].append(i)
            wv, wo = wall_of(world, via), wall_of(world, own)
            if wv <= walls_seen and (wo & walls_seen) and not (wv & wo):
                out["d"].append(i)
    plane = [g["label"][0] == "plane" for g in G]
    out["b"] = [r for r in _runs(plane, [g["label"][1] for g in G]) if len(r) >= 4]
    closed = {d["id"] for d in getattr(world, "doors", []) if d.get("state") == "closed"}
    corner = [g["label"][0] == "dihedral" and any(p.split(".")[0] in closed for p in g["label"][1].split("+"))
              for g in G]
    out["f"] = [r for r in _runs(corner, [g["label"][1] for g in G]) if len(r) >= 3]
    # the long axis of the hall the scan is in (its polygon's longest edge)
    hall_dir = None
    p = G[0]["origin"] if G else None
    for poly in getattr(world, "halls", {}).values():
        from_poly = np.asarray(poly, float)
        xs, ys = from_poly[:, 0], from_poly[:, 1]
        if p is not None and xs.min() <= p[0] <= xs.max() and ys.min() <= p[1] <= ys.max():
            e = np.roll(from_poly, -1, 0) - from_poly
            k = int(np.argmax(np.hypot(e[:, 0], e[:, 1])))
            hall_dir = math.atan2(e[k, 1], e[k, 0])
            break
    if hall_dir is not None:
        for i, g in enumerate(G):
            d = abs((g["axis"] - hall_dir + math.pi / 2) % math.pi - math.pi / 2)
            if d <= math.radians(20):
                out["e"].append(i)
    return out


_COLOURS = {"plane": "tab:blue", "diffuse": "tab:cyan", "dihedral": "tab:red", "edge": "tab:olive",
            "post": "tab:purple", "multipath": "tab:orange", "crosstalk": "tab:pink", "none": "lightgrey"}


def plot_rotational_scan(rows: list[dict], world, path, phen: dict | None = None, view: float = 6.0,
                         title: str = "Rotational sonar scan (paper Fig 7)") -> None:
    """Draw a scan like the paper's Fig 7 into PNG ``path``: walls, each bearing's axis from the
    sensor, a circle at every reading (colour = truth mechanism), letters a-f where they occur."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    phen = phen if phen is not None else scan_phenomena(rows, world)
    G = phen["groups"]
    centre = np.mean([g["origin"] for g in G], axis=0)
    fig, ax = plt.subplots(figsize=(12, 7), dpi=110)
    for s, o in zip(world.segments, world.seg_owner):
        ax.plot([s[0], s[2]], [s[1], s[3]], color="saddlebrown" if "door" in o else "black", lw=1.5)
    for c in world.posts:
        ax.add_patch(plt.Circle(c[:2], c[2], color="black", fill=False))
    ax.add_patch(plt.Circle(centre, float(np.hypot(*(G[0]["origin"] - centre))), color="grey", fill=False))
    for g in G:
        u = np.array([math.cos(g["axis"]), math.sin(g["axis"])])
        fin = g["ranges"][np.isfinite(g["ranges"]) & (g["ranges"] > 0)]
        r_end = float(fin.max()) if len(fin) else view
        P0, P1 = g["origin"], g["origin"] + min(r_end, 2 * view) * u
        ax.plot([P0[0], P1[0]], [P0[1], P1[1]], color="0.8", lw=0.5, zorder=1)
        for x in g["readings"]:
            if math.isfinite(x.range) and x.range > 0:
                q = g["origin"] + x.range * u
                ax.plot(q[0], q[1], "o", ms=3.5, mfc="none", color=_COLOURS[x.mechanism], zorder=3)
    def med(i):
        fin = G[i]["ranges"][np.isfinite(G[i]["ranges"])]
        return float(np.median(fin)) if len(fin) else 0.0

    def spread(i):
        fin = G[i]["ranges"][np.isfinite(G[i]["ranges"])]
        return float(fin.std()) if len(fin) > 1 else 0.0

    taken: list[int] = []
    pick = {  # one representative bearing per letter, distinct where possible
        "a": lambda items: min(items, key=med),
        "b": lambda runs: max(runs, key=len)[len(max(runs, key=len)) // 2],
        "c": lambda items: max(items, key=lambda i: (med(i) <= 0.75 * view, med(i))),
        "d": lambda items: min(items, key=lambda i: (i in taken, med(i) > 0.75 * view, -med(i))),
        "e": lambda items: max(items, key=spread),
        "f": lambda runs: max(runs, key=len)[len(max(runs, key=len)) // 2],
    }
    for letter in "abcdef":
        items = phen.get(letter) or []
        if not items:
            continue
        idx = pick[letter](items)
        taken.append(idx)
        g = G[idx]
        q = g["origin"] + (med(idx) + 0.3) * np.array([math.cos(g["axis"]), math.sin(g["axis"])])
        ax.annotate(letter, q, fontsize=15, fontweight="bold", color="darkgreen", ha="center", va="center")
    for m, c in _COLOURS.items():
        ax.plot([], [], "o", mfc="none", color=c, label=m)
    ax.legend(loc="upper right", fontsize=8, ncol=4)
    ax.set_xlim(centre[0] - view * 1.6, centre[0] + view * 1.6)
    ax.set_ylim(centre[1] - view * 0.8, centre[1] + view * 0.8)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (map)")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
