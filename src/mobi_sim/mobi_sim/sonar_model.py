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
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Sequence

import numpy as np

__all__ = ["SonarModelSettings", "SonarScene", "SonarRing", "SonarModel", "SonarReading", "MECHANISMS",
           "beam_gain", "post_max_off_axis", "rotational_scan"]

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
    lo = np.where(c1 > _EPS, root, np.where(np.abs(c1) <= _EPS, np.where(c0 >= 0, -np.inf, np.inf), -np.inf))
    hi = np.where(c1 < -_EPS, root, np.where(np.abs(c1) <= _EPS, np.where(c0 >= 0, np.inf, -np.inf), np.inf))
    return lo, hi


class SonarModel:
    """The echo physics for one scene and one ring. ``fire(body_pose, sensors, rng)`` fires the
    listed sensors together (crosstalk between them when enabled); ``fire_at(S, theta, rng)``
    fires free-standing sensors at positions S (B, 2) with axes theta (B,)."""

    def __init__(self, scene: SonarScene, ring: SonarRing, settings: SonarModelSettings | None = None):
        self.scene = scene
        self.ring = ring
        self.s = settings or SonarModelSettings()

    def fire(self, body_pose, sensors: Sequence[int], rng: np.random.Generator,
             simultaneous: bool = True) -> list[SonarReading]:
        S, th = self.ring.sensor_poses(body_pose, sensors)
        group = np.zeros(len(S), int) if simultaneous else np.arange(len(S))
        return self.fire_at(S, th, rng, group=group, sensor_ids=sensors)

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
        u = np.column_stack([np.cos(th), np.sin(th)])
        dlo = np.column_stack([np.cos(th - h), np.sin(th - h)])
        dhi = np.column_stack([np.cos(th + h), np.sin(th + h)])
        A, D, L2, n = sc.geometry()
        N = len(A)
        rho_plane = np.where(sc.seg_specular, st.rho_specular_plane, st.rho_rough_plane)
        parts = []

        def add(b, r, s, mech, idx, via, hit, leg1, leg2=None):
            b = np.asarray(b).reshape(-1)
            if not len(b):
                return
            leg2 = np.full((len(b), 4), np.nan) if leg2 is None else leg2.reshape(-1, 4)
            parts.append((b, r.reshape(-1), s.reshape(-1), np.full(len(b), mech), idx.reshape(-1),
                          via.reshape(-1), hit.reshape(-1, 2), np.stack([leg1.reshape(-1, 4), leg2], 1)))

        Sb = S[:, None, :]                                  # (B, 1, 2)
        if N:
            # wedge clip of each face: u-interval of the face inside each cone (B, N)
            AS = A[None] - Sb                               # (B, N, 2)
            lo1, hi1 = _interval(_cross(dlo[:, None], AS), _cross(dlo[:, None], D[None]))
            lo2, hi2 = _interval(_cross(AS, dhi[:, None]), _cross(D[None], dhi[:, None]))
            ulo = np.maximum(0.0, np.maximum(lo1, lo2))
            uhi = np.minimum(1.0, np.minimum(hi1, hi2))
            in_cone = ulo <= uhi
            # --- plane: perpendicular foot
            uf = _dot(-AS, D[None]) / L2[None]
            F = A[None] + uf[..., None] * D[None]
            v = F - Sb
            r = _norm(v)
            a = self._off_axis(u[:, None], v)
            ok = (uf >= -_EPS) & (uf <= 1 + _EPS) & (r > _EPS) & (a <= h * (1 + 1e-9))
            bi, si = np.nonzero(ok)
            if len(bi):
                s_ = rho_plane[si] * self._gain(a[bi, si]) * st.ref_range / r[bi, si]
                add(bi, r[bi, si], s_, _PLANE, si, np.full(len(bi), -1), F[bi, si],
                    np.concatenate([S[bi], F[bi, si]], 1))
            # --- diffuse: rough faces, sampled inside the cone
            rough = (~sc.seg_specular)[None] & in_cone & (st.rho_diffuse > 0)
            bi, si = np.nonzero(rough)
            if len(bi):
                K = int(st.diffuse_samples)
                t = np.linspace(0.0, 1.0, K)
                us = ulo[bi, si, None] + (uhi - ulo)[bi, si, None] * t[None]
                us = np.concatenate([us, np.clip(uf[bi, si], ulo[bi, si], uhi[bi, si])[:, None]], 1)
                P = A[si, None] + us[..., None] * D[si, None]       # (R, K+1, 2)
                v = P - S[bi, None]
                r = _norm(v)
                a = np.minimum(self._off_axis(u[bi, None], v), h)
                cosb = np.abs(_dot(n[si, None], v)) / np.maximum(r, _EPS)
                s_ = st.rho_diffuse * cosb * self._gain(a) * (st.ref_range / np.maximum(r, _EPS)) ** 2
                bb = np.repeat(bi, K + 1)
                ii = np.repeat(si, K + 1)
                add(bb, r, s_, _DIFFUSE, ii, np.full(len(bb), -1), P,
                    np.concatenate([np.repeat(S[bi], K + 1, 0), P.reshape(-1, 2)], 1))
        # --- dihedral
        if len(sc.concave):
            V = sc.concave
            w = V[None] - Sb
            r = _norm(w)
            a = self._off_axis(u[:, None], w)
            da, db = sc.concave_wedge[:, 0], sc.concave_wedge[:, 1]
            back = -w
            ap = np.where(np.isnan(da[None, :, 0]), True,
                          (_cross(da[None], back) >= -_EPS) & (_cross(back, db[None]) >= -_EPS))
            ok = (a <= h * (1 + 1e-9)) & ap & (r > _EPS)
            bi, vi = np.nonzero(ok)
            if len(bi):
                s_ = st.rho_dihedral * self._gain(a[bi, vi]) * st.ref_range / r[bi, vi]
                add(bi, r[bi, vi], s_, _DIHEDRAL, vi, np.full(len(bi), -1), V[vi],
                    np.concatenate([S[bi], V[vi]], 1))
        # --- convex edge
        if len(sc.convex) and st.rho_edge > 0:
            E = sc.convex
            w = E[None] - Sb
            r = _norm(w)
            a = self._off_axis(u[:, None], w)
            ok = (a <= h * (1 + 1e-9)) & (r > _EPS)
            if sc.convex_wedge is not None:
                da, db = sc.convex_wedge[:, 0], sc.convex_wedge[:, 1]
                back = -w
                ok &= ~((_cross(db[None], back) > _EPS) & (_cross(back, da[None]) > _EPS))
            bi, ei = np.nonzero(ok)
            if len(bi):
                s_ = st.rho_edge * self._gain(a[bi, ei]) * (st.ref_range / r[bi, ei]) ** 2
                add(bi, r[bi, ei], s_, _EDGE, ei, np.full(len(bi), -1), E[ei], np.concatenate([S[bi], E[ei]], 1))
        # --- round posts
        if len(sc.posts) and st.rho_post > 0:
            C, c = sc.posts[:, :2], sc.posts[:, 2]
            w = C[None] - Sb
            dc = _norm(w)
            a = self._off_axis(u[:, None], w)
            ok = (dc > c[None] + _EPS) & (a <= h * (1 + 1e-9))
            bi, pi = np.nonzero(ok)
            if len(bi):
                r = dc[bi, pi] - c[pi]
                P = C[pi] - c[pi, None] * w[bi, pi] / dc[bi, pi, None]
                s_ = st.rho_post * self._gain(a[bi, pi]) * np.sqrt(c[pi] / (2 * r)) * st.ref_range / r
                add(bi, r, s_, _POST, pi, np.full(len(bi), -1), P, np.concatenate([S[bi], P], 1))
        # --- multipath: mirror j (specular, inside the cone), then plane i at normal incidence or dihedral
        if N and st.multipath:
            bj, jj = np.nonzero(in_cone & sc.seg_specular[None])
            if len(bj):
                Sj = S[bj]                                           # (Q, 2)
                nj, Aj, Dj = n[jj], A[jj], D[jj]
                sside = _dot(Sj - Aj, nj)                            # signed distance of S to mirror line
                Sp = Sj - 2 * sside[:, None] * nj                    # image source (Q, 2)
                lo_q, hi_q = ulo[bj, jj], uhi[bj, jj]

                def via_mirror(T, extra_ok):
                    """T (Q, X, 2) targets; returns ok, Q-points, off-axis of the emission."""
                    tside = _dot(T - Aj[:, None], nj[:, None])
                    same = (np.sign(tside) == np.sign(sside)[:, None]) & (np.abs(tside) > 1e-7)
                    vST = T - Sp[:, None]
                    with np.errstate(divide="ignore", invalid="ignore"):
                        tq = _dot(Aj[:, None] - Sp[:, None], nj[:, None]) / _dot(vST, nj[:, None])
                        Qp = Sp[:, None] + tq[..., None] * vST
                        uq = _dot(Qp - Aj[:, None], Dj[:, None]) / _dot(Dj, Dj)[:, None]
                        okk = (extra_ok & same & (tq > 0) & (tq < 1) & (uq >= lo_q[:, None] - 1e-9)
                               & (uq <= hi_q[:, None] + 1e-9))
                    aa = self._off_axis(u[bj][:, None], Qp - Sj[:, None])
                    return okk & (aa <= h * (1 + 1e-9)), Qp, aa

                # plane targets
                ASp = A[None] - Sp[:, None]                          # (Q, N, 2)
                uf2 = _dot(-ASp, D[None]) / L2[None]
                F2 = A[None] + uf2[..., None] * D[None]
                okp = (uf2 >= -_EPS) & (uf2 <= 1 + _EPS) & (jj[:, None] != np.arange(N)[None])
                okp, Qp, aa = via_mirror(F2, okp)
                qi, ti = np.nonzero(okp)
                if len(qi):
                    r = _norm(F2[qi, ti] - Sp[qi])
                    s_ = st.rho_mirror * rho_plane[ti] * self._gain(aa[qi, ti]) * st.ref_range / r
                    add(bj[qi], r, s_, _MULTI, ti, jj[qi], F2[qi, ti], np.concatenate([Sj[qi], Qp[qi, ti]], 1),
                        np.concatenate([Qp[qi, ti], F2[qi, ti]], 1))
                # dihedral targets
                if len(sc.concave):
                    V = sc.concave
                    Vt = np.broadcast_to(V[None], (len(bj), len(V), 2))
                    back = Sp[:, None] - V[None]
                    da, db = sc.concave_wedge[:, 0], sc.concave_wedge[:, 1]
                    ap = np.where(np.isnan(da[None, :, 0]), True,
                                  (_cross(da[None], back) >= -_EPS) & (_cross(back, db[None]) >= -_EPS))
                    okd, Qd, ad = via_mirror(Vt, ap)
                    qi, vi = np.nonzero(okd)
                    if len(qi):
                        r = _norm(V[vi] - Sp[qi])
                        s_ = st.rho_mirror * st.rho_dihedral * self._gain(ad[qi, vi]) * st.ref_range / r
                        add(bj[qi], r, s_, _MULTI, -1 - vi, jj[qi], V[vi], np.concatenate([Sj[qi], Qd[qi, vi]], 1),
                            np.concatenate([Qd[qi, vi], V[vi]], 1))
        # --- crosstalk between sensors fired together
        if N and st.crosstalk and group is not None and B > 1:
            g = np.asarray(group).reshape(-1)
            src, rcv = np.nonzero((g[:, None] == g[None, :]) & ~np.eye(B, dtype=bool))
            if len(src):
                Ss, Sr = S[src], S[rcv]
                d_s = _dot(Ss[:, None] - A[None], n[None])           # (X, N)
                d_r = _dot(Sr[:, None] - A[None], n[None])
                Sp = Ss[:, None] - 2 * d_s[..., None] * n[None]
                with np.errstate(divide="ignore", invalid="ignore"):
                    tq = d_s / np.where(np.abs(d_s + d_r) > _EPS, d_s + d_r, np.nan)   # along S_src' -> S_rcv
                    Qx = Sp + tq[..., None] * (Sr[:, None] - Sp)
                    uq = _dot(Qx - A[None], D[None]) / L2[None]
                a_s = self._off_axis(u[src][:, None], Qx - Ss[:, None])
                a_r = self._off_axis(u[rcv][:, None], Qx - Sr[:, None])
                ok = ((np.sign(d_s) == np.sign(d_r)) & (np.abs(d_s) > _EPS) & (uq >= -_EPS) & (uq <= 1 + _EPS)
                      & (a_s <= h * (1 + 1e-9)) & (a_r <= h * (1 + 1e-9)))
                xi, ii = np.nonzero(ok)
                if len(xi):
                    r = 0.5 * _norm(Sr[xi] - Sp[xi, ii])
                    s_ = (rho_plane[ii] * np.exp(-st.beam_falloff * (a_s[xi, ii] ** 2 + a_r[xi, ii] ** 2) / (2 * h * h))
                          * st.ref_range / r)
                    add(rcv[xi], r, s_, _CROSS, ii, src[xi], Qx[xi, ii], np.concatenate([Ss[xi], Qx[xi, ii]], 1),
                        np.concatenate([Qx[xi, ii], Sr[xi]], 1))
        if not parts:
            z = np.zeros(0)
            return {"b": z.astype(int), "r": z, "s": z, "mech": z.astype(int), "idx": z.astype(int),
                    "via": z.astype(int), "hit": np.zeros((0, 2)), "legs": np.zeros((0, 2, 4))}
        cols = list(zip(*parts))
        keys = ("b", "r", "s", "mech", "idx", "via", "hit", "legs")
        return {k: np.concatenate(c) for k, c in zip(keys, cols)}

    def blocked(self, legs: np.ndarray) -> np.ndarray:
        """(C,) True where any leg of a path (C, 2, 4) crosses a face or round post strictly
        between its ends (NaN legs never block)."""
        C = len(legs)
        if C == 0:
            return np.zeros(0, bool)
        L = legs.reshape(-1, 4)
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
        return out.reshape(C, 2).any(1)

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
                r_pub = r_meas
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
