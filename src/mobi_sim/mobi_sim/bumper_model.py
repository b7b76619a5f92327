"""The twelve bumpers on the nonregular dodecagon (paper section 4.2, SCIENCE.md section 6).

Pure module: numpy only, no rclpy. Bumper k is the edge from vertex k to vertex k+1 of
``mobi_common.description.bumper_polygon`` (counter-clockwise, centred at k * 30 deg), a compliant
shell of ``depth`` whose tape switch closes after ``travel``.

For edge k with ends A_k, B_k in map, unit direction t_k, outward normal n_k (right of t_k for a
counter-clockwise polygon) and apothem a_k (distance from the body centre to the edge line), a
point P has along-edge coordinate ``s = (P - A_k) . t_k`` and penetration ``delta = (A_k - P) . n_k``
(> 0 inside). Bumper k is *pressed* when some obstacle point with ``0 <= s <= |B_k - A_k|`` and
``delta <= a_k`` (its own half of the body) reaches ``delta >= travel``; the penetration of bumper
k is the largest such delta and its contact point is where it is reached:

* a face (wall, door panel or jamb, square post side: every world segment, whose ends are the wall
  ends and door edges): the segment clipped to that region; delta is linear along it, so the
  maximum sits at a clipped end (the midpoint of the deepest part when it lies parallel);
* a round post (centre C, radius c): ``delta(C) + c`` at the point ``C - c n_k`` when
  ``0 <= s(C) <= |B_k - A_k|``, else the deepest point of the circle on the region's side
  boundary ``s = 0`` or ``s = |B_k - A_k|``: ``delta(C) + sqrt(c^2 - (s0 - s(C))^2)``.

So a wall met face-on presses its bumper and the two neighbours (near the shared vertices a face
parallel to edge k penetrates edge k+-1 by delta / cos 30 deg), a wall or a corner met at vertex k
presses bumpers k-1 and k, and a post or a door edge on the middle of face k presses bumper k.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["BumperRing", "BumperModel", "BumperResult"]

_EPS = 1e-12


@dataclass(frozen=True)
class BumperRing:
    """The dodecagon in base_link: polygon (12, 2) [m] counter-clockwise, depth and travel [m]."""

    polygon: np.ndarray
    depth: float
    travel: float

    def __post_init__(self):
        p = np.asarray(self.polygon, float).reshape(-1, 2)
        object.__setattr__(self, "polygon", p)
        if len(p) < 3:
            raise ValueError(f"BumperRing: polygon needs >= 3 vertices, got {len(p)}")
        area = 0.5 * float(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))
        if not area > 0:
            raise ValueError("BumperRing: polygon must be counter-clockwise with positive area")
        if not (self.depth > 0 and 0 < self.travel <= self.depth):
            raise ValueError(f"BumperRing: need depth > 0 and 0 < travel <= depth, got depth={self.depth}, "
                             f"travel={self.travel}")

    @classmethod
    def from_robot(cls, robot: dict) -> "BumperRing":
        from mobi_common.description import bumper_polygon

        b = robot["bumpers"]
        return cls(polygon=bumper_polygon(robot), depth=float(b["depth"]), travel=float(b["travel"]))

    @property
    def count(self) -> int:
        return len(self.polygon)

    def edges(self, body_pose):
        """Edge arrays in map for base_link pose (x, y, yaw): A (12, 2), t (12, 2) unit, n (12, 2)
        outward unit, length (12,), apothem (12,)."""
        x, y, yaw = (float(v) for v in body_pose)
        c, s = math.cos(yaw), math.sin(yaw)
        P = self.polygon @ np.array([[c, s], [-s, c]]) + np.array([x, y])
        A = P
        Bv = np.roll(P, -1, axis=0)
        d = Bv - A
        L = np.hypot(d[:, 0], d[:, 1])
        t = d / L[:, None]
        n = np.column_stack([t[:, 1], -t[:, 0]])
        apo = np.einsum("ij,ij->i", A - np.array([x, y]), n)
        return A, t, n, L, apo


@dataclass
class BumperResult:
    """pressed (12,) bool; penetration (12,) [m] (-inf when nothing reaches the bumper's region);
    point (12, 2) deepest obstacle point per bumper in map (NaN when none); owner (12,) str."""

    pressed: np.ndarray
    penetration: np.ndarray
    point: np.ndarray
    owner: list
    clearance: float = math.inf   # [m] distance from the circumscribed circle to the nearest obstacle (<= 0: touching it)

    def contacts(self) -> list[dict]:
        """Truth contacts of the pressed bumpers: bumper, point [x, y] (map), penetration, owner."""
        return [{"bumper": int(k), "point": [round(float(self.point[k, 0]), 6), round(float(self.point[k, 1]), 6)],
                 "penetration": round(float(self.penetration[k]), 6), "owner": self.owner[k]}
                for k in np.nonzero(self.pressed)[0]]


class BumperModel:
    """Contact of the bumper ring with the world's faces (N, 4) and round posts (P, 3)."""

    def __init__(self, ring: BumperRing, segments, seg_owner, posts=None, post_owner=None):
        self.ring = ring
        self.segments = np.asarray(segments, float).reshape(-1, 4)
        self.seg_owner = list(seg_owner)
        self.posts = np.zeros((0, 3)) if posts is None else np.asarray(posts, float).reshape(-1, 3)
        self.post_owner = list(post_owner or [])
        if len(self.seg_owner) != len(self.segments) or len(self.post_owner) != len(self.posts):
            raise ValueError("BumperModel: owners must match segments and posts")

    @classmethod
    def from_world(cls, ring: BumperRing, world) -> "BumperModel":
        return cls(ring, world.segments, world.seg_owner, world.posts, world.post_owner)

    def press(self, body_pose) -> BumperResult:
        """Bumper state at base_link ``body_pose`` (x, y, yaw) in map (see the module docstring)."""
        A, t, n, L, apo = self.ring.edges(body_pose)
        K = len(A)
        best = np.full(K, -np.inf)
        point = np.full((K, 2), np.nan)
        owner = [""] * K
        reach = float(np.max(np.hypot(*self.ring.polygon.T))) + 1e-6
        ctr = np.asarray(body_pose, float)[:2]
        near = np.zeros(0, int)
        if len(self.segments):   # only faces within the circumradius can touch
            P0, W = self.segments[:, :2], self.segments[:, 2:] - self.segments[:, :2]
            lam = np.clip(np.einsum("ij,ij->i", ctr - P0, W) / np.einsum("ij,ij->i", W, W), 0.0, 1.0)
            dist = np.hypot(*(P0 + lam[:, None] * W - ctr).T)
            near = np.nonzero(dist <= reach)[0]
            clearance = float(dist.min()) - reach
        else:
            clearance = math.inf
        post_near = np.zeros(0, int)
        if len(self.posts):
            pd = np.hypot(*(self.posts[:, :2] - ctr).T) - self.posts[:, 2]
            post_near = np.nonzero(pd <= reach)[0]
            clearance = min(clearance, float(pd.min()) - reach)
        if len(near):
            P0, P1 = self.segments[near, :2], self.segments[near, 2:]
            W = P1 - P0
            # s(lam) = s0 + lam s1, delta(lam) = d0 + lam d1 for W(lam) = P0 + lam W, lam in [0, 1]
            rel = P0[None] - A[:, None]                                # (K, N, 2)
            s0 = np.einsum("knj,kj->kn", rel, t)
            s1 = W @ t.T                                               # (N, K)
            s1 = s1.T
            d0 = -np.einsum("knj,kj->kn", rel, n)
            d1 = -(W @ n.T).T
            lo = np.zeros_like(s0)
            hi = np.ones_like(s0)
            for c0, c1 in ((s0, s1), (L[:, None] - s0, -s1), (apo[:, None] - d0, -d1)):   # each c0 + lam c1 >= 0
                with np.errstate(divide="ignore", invalid="ignore"):
                    root = -c0 / c1
                pos, neg, flat = c1 > _EPS, c1 < -_EPS, np.abs(c1) <= _EPS
                lo = np.where(pos, np.maximum(lo, root), lo)
                hi = np.where(neg, np.minimum(hi, root), hi)
                bad = flat & (c0 < -1e-12)
                hi = np.where(bad, -np.inf, hi)
            ok = lo <= hi
            lo, hi = np.where(ok, lo, 0.0), np.where(ok, hi, 0.0)
            dlo, dhi = d0 + lo * d1, d0 + hi * d1
            dmax = np.where(ok, np.maximum(dlo, dhi), -np.inf)
            lam = np.where(np.abs(dlo - dhi) <= 1e-9, 0.5 * (lo + hi), np.where(dlo > dhi, lo, hi))
            j = np.argmax(dmax, axis=1)
            kk = np.arange(K)
            best = dmax[kk, j]
            point = P0[j] + lam[kk, j][:, None] * W[j]
            owner = [self.seg_owner[int(near[j[k]])] if np.isfinite(best[k]) else "" for k in range(K)]
            point[~np.isfinite(best)] = np.nan
        if len(post_near):
            C, c = self.posts[post_near, :2], self.posts[post_near, 2]
            rel = C[None] - A[:, None]
            sc = np.einsum("knj,kj->kn", rel, t)                      # (K, P)
            dc = -np.einsum("knj,kj->kn", rel, n)
            cand = np.where((sc >= 0) & (sc <= L[:, None]), dc + c[None], -np.inf)
            cpt = C[None] - c[None, :, None] * n[:, None]
            for s_edge in (np.zeros(K), L):
                off = s_edge[:, None] - sc
                ok = np.abs(off) <= c[None]
                val = np.where(ok, dc + np.sqrt(np.maximum(c[None] ** 2 - off ** 2, 0.0)), -np.inf)
                better = val > cand
                pt = A[:, None] + s_edge[:, None, None] * t[:, None] - np.where(ok, val, 0.0)[..., None] * n[:, None]
                cand = np.where(better, val, cand)
                cpt = np.where(better[..., None], pt, cpt)
            cand = np.where(cand <= apo[:, None] + c[None], cand, -np.inf)
            j = np.argmax(cand, axis=1)
            for k in range(K):
                if cand[k, j[k]] > best[k]:
                    best[k] = cand[k, j[k]]
                    point[k] = cpt[k, j[k]]
                    owner[k] = self.post_owner[int(post_near[j[k]])]
        pressed = best >= self.ring.travel - 1e-12
        return BumperResult(pressed=pressed, penetration=best, point=point, owner=owner, clearance=clearance)
