"""Pure rendering of Mobi's stereo pair from the 2.5-D world (no rclpy, no message types).

Geometry (all lengths in metres, angles in radians)
---------------------------------------------------
* ``base_link`` on the floor at the robot centre; the pan axis is the vertical through it, the
  tilt axis is horizontal at ``cameras.head_height`` and passes through both optical centres.
  The optical centres sit at +-d (d = baseline / 2) along the head's lateral axis: the left
  camera at +d to the head's left, the right camera at -d.
* ``pan`` rotates the head counter-clockwise about base_link z (pan = 0: looking along base_link x).
  ``tilt`` is a rotation about the head's left (+y) axis with the REP-103 sign: tilt > 0 pitches
  the optical axes **down**.
* Camera frames are optical frames: z forward, x right, y down. Pixel (u, v) has its centre at
  integer (u, v); the principal point is (c_x, c_y) = ((W-1)/2, (H-1)/2); focal length f [px].
  With tilt = 0 a vertical edge at (X, Z) in a camera's frame lies on column u = f X / Z + c_x and,
  in the head frame (origin midway between the cameras), x_l = f (X + d) / Z, x_r = f (X - d) / Z,
  disparity D = x_l - x_r = 2 d f / Z (SCIENCE.md section 7).

Rendering
---------
The world is 2.5-D: every face is a vertical wall from floor (z = 0) to ceiling. For an untilted
("level") camera each image column back-projects to a vertical plane, so one horizontal ray per
(sub-)column gives the first face hit at depth Z along the optical axis; that face covers the rows
``[c_y - f (ceiling - h)/Z, c_y + f h / Z]``, the ceiling lies above and the floor below. Rows get
exact area coverage at those boundaries; columns are supersampled ``supersample`` times (box
filter), so an edge's sub-pixel column is quantised to 1/supersample px (sigma 1/(S sqrt 12)).
A tilted camera is a pure rotation of the level one about its optical centre, so its image is the
level image warped by the homography K R K^-1 (``cv2.remap``, bilinear) from a level rendering that
covers the tilted field of view.

Shading: a face of grey g (0..255) appears as g * (ambient + (1 - ambient) (n . l)^2), n its unit
normal, l a fixed horizontal light direction (``light_azimuth`` in map); the square makes both sides
of a wall alike and keeps a round post's shading smooth (no crease where n is normal to l).
Coplanar faces of equal grey render identically (no fake edge) while corners differ. Round posts
are shaded by the normal at the hit point. Floor and ceiling are flat greys. Sensor noise: i.i.d. Gaussian of sigma
``pixel_noise`` grey levels per pixel from the caller's seeded generator (16-bit inverse-transform
draws, see ``add_noise``), then rounding to uint8.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import cv2
import numpy as np

_EPS = 1e-12


# ----------------------------------------------------------------------------------------------
# inputs

@dataclass(frozen=True)
class Scene:
    """The part of a world the cameras see. Built from a ``World`` by :meth:`from_world`, or by hand.

    segments : (N, 4) [x0, y0, x1, y1] vertical faces in map [m]; seg_grey : (N,) 0..255
    posts : (P, 3) round posts x, y, radius [m]; post_grey : (P,)
    verticals : (V, 2) candidate vertical edges in map (polyline vertices, door and post corners)
    vertical_owner : (V,) labels; ceiling : [m]
    """

    segments: np.ndarray
    seg_grey: np.ndarray
    ceiling: float
    posts: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    post_grey: np.ndarray = field(default_factory=lambda: np.zeros(0))
    verticals: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    vertical_owner: tuple = ()
    post_owner: tuple = ()

    def __post_init__(self):
        seg = np.asarray(self.segments, dtype=float).reshape(-1, 4)
        if len(np.asarray(self.seg_grey).reshape(-1)) != len(seg):
            raise ValueError("Scene: seg_grey must have one grey per segment")
        if not self.ceiling > 0:
            raise ValueError(f"Scene: ceiling must be > 0, got {self.ceiling!r}")
        object.__setattr__(self, "segments", seg)
        object.__setattr__(self, "seg_grey", np.asarray(self.seg_grey, dtype=float).reshape(-1))
        object.__setattr__(self, "posts", np.asarray(self.posts, dtype=float).reshape(-1, 3))
        object.__setattr__(self, "post_grey", np.asarray(self.post_grey, dtype=float).reshape(-1))
        object.__setattr__(self, "verticals", np.asarray(self.verticals, dtype=float).reshape(-1, 2))
        if len(self.vertical_owner) != len(self.verticals):
            object.__setattr__(self, "vertical_owner", tuple(f"vertical_{i}" for i in range(len(self.verticals))))
        if len(self.post_owner) != len(self.posts):
            object.__setattr__(self, "post_owner", tuple(f"post_{i}" for i in range(len(self.posts))))
        d = self.segments[:, 2:] - self.segments[:, :2]
        ln = np.hypot(d[:, 0], d[:, 1])
        if np.any(ln <= 0):
            raise ValueError(f"Scene: zero-length segment(s) at index {np.nonzero(ln <= 0)[0].tolist()}")
        object.__setattr__(self, "_normals", np.column_stack([-d[:, 1], d[:, 0]]) / ln[:, None])

    @classmethod
    def from_world(cls, world) -> "Scene":
        """The camera-visible geometry of a ``mobi_sim.world.World`` (duck-typed)."""
        return cls(segments=world.segments, seg_grey=world.seg_grey, ceiling=float(world.ceiling),
                   posts=world.posts, post_grey=world.post_grey, verticals=world.verticals,
                   vertical_owner=tuple(world.vertical_owner), post_owner=tuple(world.post_owner))


@dataclass(frozen=True)
class Rig:
    """The stereo head from the robot description (``cameras`` and ``pan_tilt`` sections)."""

    f: float                 # focal length [px]
    width: int
    height: int
    baseline: float          # 2d [m]
    head_height: float       # tilt axis / optical centres above the floor [m]
    pixel_noise: float       # grey-level sigma
    pan_limits: tuple
    tilt_limits: tuple
    max_speed: float         # [rad/s]
    angle_sigma: float       # [rad] head encoder sigma

    @property
    def cx(self) -> float:
        return (self.width - 1) / 2.0

    @property
    def cy(self) -> float:
        return (self.height - 1) / 2.0

    @property
    def d(self) -> float:
        return self.baseline / 2.0

    @classmethod
    def from_description(cls, robot: dict) -> "Rig":
        c, p = robot["cameras"], robot["pan_tilt"]
        return cls(f=float(c["focal_length"]), width=int(c["width"]), height=int(c["height"]),
                   baseline=float(c["baseline"]), head_height=float(c["head_height"]),
                   pixel_noise=float(c.get("pixel_noise", 0.0)),
                   pan_limits=tuple(float(v) for v in p["pan_limits"]),
                   tilt_limits=tuple(float(v) for v in p["tilt_limits"]),
                   max_speed=float(p["max_speed"]), angle_sigma=float(p.get("angle_sigma", 0.0)))

    def K(self) -> np.ndarray:
        """(3, 3) intrinsic matrix."""
        return np.array([[self.f, 0.0, self.cx], [0.0, self.f, self.cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class RenderSettings:
    supersample: int = field(default=4, metadata={"description": "rays per pixel column (box filter)"})
    floor_grey: float = field(default=60.0, metadata={"description": "floor grey level 0..255"})
    ceiling_grey: float = field(default=215.0, metadata={"description": "ceiling grey level 0..255"})
    ambient: float = field(default=0.75, metadata={"description": "shading: fraction of a face's grey lit regardless of its normal"})
    light_azimuth: float = field(default=0.6, metadata={"description": "shading: horizontal light direction in map [rad]"})
    truth_min_contrast: float = field(default=4.0, metadata={"description": "truth: least grey step (noiseless, both images) for a vertical to count as visible"})
    truth_min_rows: float = field(default=20.0, metadata={"description": "truth: least image length [px] of a visible vertical"})
    truth_margin_px: float = field(default=4.0, metadata={"description": "truth: least distance of a visible vertical from the image side [px]"})

    def __post_init__(self):
        if int(self.supersample) < 1:
            raise ValueError(f"supersample must be >= 1, got {self.supersample}")
        if not 0.0 <= self.ambient <= 1.0:
            raise ValueError(f"ambient must be in [0, 1], got {self.ambient}")
        for k in ("floor_grey", "ceiling_grey"):
            if not 0.0 <= getattr(self, k) <= 255.0:
                raise ValueError(f"{k} must be in [0, 255]")
        if self.truth_min_contrast < 0 or self.truth_min_rows < 0 or self.truth_margin_px < 0:
            raise ValueError("truth_min_contrast, truth_min_rows, truth_margin_px must be >= 0")


# ----------------------------------------------------------------------------------------------
# head geometry

def head_axes(pose, pan: float):
    """Head forward and right unit vectors (2,) in map for robot ``pose`` (3,) and ``pan``."""
    a = float(pose[2]) + float(pan)
    fwd = np.array([math.cos(a), math.sin(a)])
    rgt = np.array([math.sin(a), -math.cos(a)])
    return fwd, rgt


def camera_centres(pose, pan: float, rig: Rig):
    """Optical centres (2,) in map of the left (head centre - d * right) and right camera."""
    fwd, rgt = head_axes(pose, pan)
    c = np.asarray(pose[:2], dtype=float)
    return c - rig.d * rgt, c + rig.d * rgt


def tilt_rotation(tilt: float) -> np.ndarray:
    """R (3, 3) taking tilted-camera optical coordinates into the level camera's (tilt > 0: down)."""
    c, s = math.cos(tilt), math.sin(tilt)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])


# ----------------------------------------------------------------------------------------------
# ray casting

def cast_rays(scene: Scene, origin, dirs: np.ndarray, light_azimuth: float, ambient: float,
              exclude_post: int = -1, segments: np.ndarray | None = None):
    """First hit of horizontal rays ``origin + t * dirs`` (dirs (R, 2), not necessarily unit).

    Returns ``t`` (R,) ray parameter (inf: no hit; with dirs whose forward component is 1, t is
    the depth Z along the optical axis), ``grey`` (R,) shaded grey of the face hit (nan: none),
    ``kind`` (R,) 0 none, 1 segment, 2 post, ``index`` (R,) which segment/post.
    ``segments`` (optional, increasing indices): test only these faces, for a caller that knows the
    others cannot be hit by any of the rays (same result, less work).
    """
    o = np.asarray(origin, dtype=float)
    dirs = np.asarray(dirs, dtype=float).reshape(-1, 2)
    R = len(dirs)
    t_best = np.full(R, np.inf)
    kind = np.zeros(R, dtype=np.int8)
    index = np.full(R, -1, dtype=np.int64)
    light = np.array([math.cos(light_azimuth), math.sin(light_azimuth)])
    grey = np.full(R, np.nan)
    seg = scene.segments
    sel = None
    if segments is not None:
        sel = np.asarray(segments, dtype=np.int64).reshape(-1)
        seg = seg[sel]
    if len(seg):
        p0 = seg[:, :2] - o                  # (N, 2)
        e = seg[:, 2:] - seg[:, :2]          # (N, 2)
        den = dirs[:, 0:1] * e[None, :, 1] - dirs[:, 1:2] * e[None, :, 0]      # cross(dir, e) (R, N)
        num_t = p0[None, :, 0] * e[None, :, 1] - p0[None, :, 1] * e[None, :, 0]  # cross(p0, e)
        num_s = p0[None, :, 0] * dirs[:, 1:2] - p0[None, :, 1] * dirs[:, 0:1]    # cross(p0, dir)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = num_t / den
            s = num_s / den
        ok = (np.abs(den) > _EPS) & (t > 1e-9) & (s >= -1e-12) & (s <= 1.0 + 1e-12)
        t[~ok] = np.inf
        j = np.argmin(t, axis=1)
        tj = t[np.arange(R), j]
        hit = np.isfinite(tj)
        if sel is not None:
            j = sel[j]
        t_best[hit] = tj[hit]
        kind[hit] = 1
        index[hit] = j[hit]
        shade = ambient + (1.0 - ambient) * (scene._normals @ light) ** 2   # (N,)
        grey[hit] = scene.seg_grey[j[hit]] * shade[j[hit]]
    for k, (px, py, r) in enumerate(scene.posts):
        if k == exclude_post:
            continue
        oc = o - np.array([px, py])
        a = np.einsum("ij,ij->i", dirs, dirs)
        b = 2.0 * dirs @ oc
        c = oc @ oc - r * r
        disc = b * b - 4.0 * a * c
        with np.errstate(invalid="ignore"):
            tk = (-b - np.sqrt(disc)) / (2.0 * a)
        ok = (disc > 0) & (tk > 1e-9) & (tk < t_best)
        if np.any(ok):
            t_best[ok] = tk[ok]
            kind[ok] = 2
            index[ok] = k
            hp = o + tk[ok, None] * dirs[ok]
            n = (hp - np.array([px, py])) / r
            grey[ok] = scene.post_grey[k] * (ambient + (1.0 - ambient) * (n @ light) ** 2)
    return t_best, grey, kind, index


# ----------------------------------------------------------------------------------------------
# level rendering and the tilt warp

def render_level(scene: Scene, centre, fwd, rgt, rig: Rig, settings: RenderSettings,
                 cols: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Noiseless float32 image of a level camera at ``centre`` (2,) looking along ``fwd``.

    ``cols`` (W',) and ``rows`` (H',) are pixel-centre coordinates relative to the principal point
    (x = u - c_x, y = v - c_y); returns (H', W') grey levels with exact row coverage and
    ``supersample``-fold column supersampling.
    """
    S = int(settings.supersample)
    offs = (np.arange(S) + 0.5) / S - 0.5
    xs = (cols[:, None] + offs[None, :]).reshape(-1)            # (W'*S,) sub-column x [px]
    dirs = fwd[None, :] + (xs / rig.f)[:, None] * rgt[None, :]  # forward component 1: t = Z
    Z, grey, _, _ = cast_rays(scene, centre, dirs, settings.light_azimuth, settings.ambient,
                              segments=_faces_in_view(scene, centre, fwd, rgt, xs.min() / rig.f, xs.max() / rig.f))
    h, ceil = rig.head_height, scene.ceiling
    with np.errstate(divide="ignore"):
        vt = np.where(np.isfinite(Z), -rig.f * (ceil - h) / Z, 0.0)   # wall top, relative to c_y
        vb = np.where(np.isfinite(Z), rig.f * h / Z, 0.0)             # wall bottom
    wall = np.where(np.isfinite(Z), grey, settings.ceiling_grey)
    cg, fg = settings.ceiling_grey, settings.floor_grey
    # value(v) = ceil + (wall - ceil) * clip(v + .5 - vt) + (floor - wall) * clip(v + .5 - vb)
    if len(rows) > 1 and np.all(np.diff(rows) == 1.0):
        return _compose_unit_rows(vt, vb, wall, cg, fg, S, len(cols), float(rows[0]), len(rows))
    r = rows.astype(np.float32)[:, None] + np.float32(0.5)
    vt32 = vt.reshape(-1, S).astype(np.float32)
    vb32 = vb.reshape(-1, S).astype(np.float32)
    w32 = wall.reshape(-1, S).astype(np.float32)
    img = np.zeros((len(rows), len(cols)), dtype=np.float32)
    for s in range(S):
        a = np.clip(r - vt32[None, :, s], 0.0, 1.0)
        b = np.clip(r - vb32[None, :, s], 0.0, 1.0)
        img += (w32[:, s] - cg)[None, :] * a + (fg - w32[:, s])[None, :] * b
    img *= np.float32(1.0 / S)
    img += np.float32(cg)
    return img


def _faces_in_view(scene: Scene, centre, fwd, rgt, x_min: float, x_max: float) -> np.ndarray:
    """Indices of the faces a fan of rays ``fwd + x rgt`` (x in [x_min, x_max]) from ``centre`` can
    hit: drops faces wholly behind the camera or wholly beyond one side of the fan (conservative,
    with a margin; the faces kept are tested exactly by cast_rays)."""
    seg = scene.segments
    if not len(seg):
        return np.zeros(0, dtype=np.int64)
    P = seg.reshape(-1, 2, 2) - np.asarray(centre, dtype=float)     # (N, 2 ends, 2)
    z = P @ fwd                                                      # forward coordinate of each end
    x = P @ rgt                                                      # rightward coordinate
    tol = 1e-6 * (1.0 + np.abs(z) + np.abs(x))
    behind = np.all(z < -tol, axis=1)
    left = np.all(x - x_min * z < -tol, axis=1)                      # beyond the fan's left ray
    right = np.all(x - x_max * z > tol, axis=1)                      # beyond its right ray
    return np.nonzero(~(behind | left | right))[0]


def _compose_unit_rows(vt, vb, wall, cg: float, fg: float, S: int, W: int, row0: float, H: int) -> np.ndarray:
    """render_level's row composition for unit-spaced rows ``row0 + i`` (i < H), done by running sums.

    Each boundary b (wall top vt, wall bottom vb) of a sub-column adds ``coef * clip(row + .5 - b, 0, 1)``:
    zero above row m = floor(b - row0 - .5) + 1, ``frac = m - (b - row0 - .5)`` at row m and 1 below.
    The increments (frac at m, 1 - frac at m + 1) are scattered per column and summed down the rows,
    which is the same image as evaluating every clip, without the (H, W) work per sub-column."""
    coef_t = (wall - cg).reshape(-1)
    coef_b = (fg - wall).reshape(-1)
    col = np.repeat(np.arange(W), S)
    bnd = np.concatenate([vt.reshape(-1), vb.reshape(-1)])
    coef = np.concatenate([coef_t, coef_b])
    cc = np.concatenate([col, col])
    q = bnd - row0 - 0.5
    m = np.floor(np.clip(q, -4.0, H + 4.0)) + 1.0
    frac = np.where(q < -2.0, 1.0, m - q)                 # far above the image: fully past it
    pa = np.clip(m + 1.0, 0, H + 1).astype(np.int64)      # position i + 1 holds row i; 0: above the image
    pb = np.clip(m + 2.0, 0, H + 1).astype(np.int64)
    idx = np.concatenate([pa * W + cc, pb * W + cc])
    wts = np.concatenate([coef * frac, coef * (1.0 - frac)])
    acc = np.bincount(idx, weights=wts, minlength=(H + 2) * W).reshape(H + 2, W)
    # the running sum down the rows, one row of W at a time: the same additions in the same order as
    # np.cumsum(acc, axis=0) (bit for bit), about 8x faster (cumsum strides down each column)
    add = np.add
    for i in range(1, H + 2):
        add(acc[i - 1], acc[i], out=acc[i])
    img = acc[1:H + 1]
    img *= 1.0 / S
    img += cg
    return img.astype(np.float32)


@lru_cache(maxsize=16)
def _tilt_maps(f: float, width: int, height: int, tilt: float):
    """Maps for cv2.remap from a level rendering to the tilted image, and the level window.

    Returns (map_x, map_y, cols, rows): for tilted pixel (u, v) the level pixel (map_x, map_y) in
    the window whose pixel centres relative to the principal point are ``cols`` x ``rows``.
    """
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    ray = np.stack([(u - cx) / f, (v - cy) / f, np.ones_like(u)], axis=-1) @ tilt_rotation(tilt).T
    xl = f * ray[..., 0] / ray[..., 2]
    yl = f * ray[..., 1] / ray[..., 2]
    c0, c1 = math.floor(xl.min()) - 2, math.ceil(xl.max()) + 2
    r0, r1 = math.floor(yl.min()) - 2, math.ceil(yl.max()) + 2
    cols = np.arange(c0, c1 + 1, dtype=float)
    rows = np.arange(r0, r1 + 1, dtype=float)
    return (xl - c0).astype(np.float32), (yl - r0).astype(np.float32), cols, rows


def render_camera(scene: Scene, pose, pan: float, tilt: float, which: str, rig: Rig,
                  settings: RenderSettings) -> np.ndarray:
    """Noiseless float32 (H, W) image of camera ``which`` ('left' | 'right')."""
    fwd, rgt = head_axes(pose, pan)
    cl, cr = camera_centres(pose, pan, rig)
    centre = cl if which == "left" else cr
    if abs(tilt) < 1e-12:
        cols = np.arange(rig.width, dtype=float) - rig.cx
        rows = np.arange(rig.height, dtype=float) - rig.cy
        return render_level(scene, centre, fwd, rgt, rig, settings, cols, rows)
    mx, my, cols, rows = _tilt_maps(rig.f, rig.width, rig.height, round(float(tilt), 12))
    level = render_level(scene, centre, fwd, rgt, rig, settings, cols, rows)
    return cv2.remap(level, mx, my, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


@lru_cache(maxsize=1)
def _normal_table() -> np.ndarray:
    """(65536,) float32 standard-normal quantiles at (k + 1/2) / 65536, rescaled to unit variance."""
    from scipy.special import ndtri

    q = ndtri((np.arange(65536, dtype=np.float64) + 0.5) / 65536.0)
    q -= q.mean()
    q /= np.sqrt(np.mean(q * q))
    return q.astype(np.float32)


def add_noise(img: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """uint8 image: ``img`` + sigma n per pixel, rounded (half to even) and clipped to 0..255.

    n is i.i.d. standard normal, drawn by inverse transform from 16 random bits per pixel of the
    caller's generator (``rng.bytes``): a 65536-level quantile table with mean 0 and variance 1
    exactly, tails cut at 4.3 sigma (probability 2e-5). About 3x cheaper than ``rng.normal`` of a
    float64 image, which mattered at 2 x 640 x 480 pixels per frame."""
    if not sigma > 0:
        return np.clip(np.rint(img.astype(np.float64)), 0, 255).astype(np.uint8)
    idx = np.frombuffer(rng.bytes(2 * img.size), dtype="<u2").reshape(img.shape)
    out = _normal_table()[idx]
    out *= np.float32(sigma)
    out += img
    np.rint(out, out=out)
    np.clip(out, 0, 255, out=out)
    return out.astype(np.uint8)


def render_pair(scene: Scene, pose, pan: float, tilt: float, rig: Rig, settings: RenderSettings,
                rng: np.random.Generator | None = None, noise: float | None = None):
    """(left, right) uint8 (H, W) images; ``noise`` defaults to ``rig.pixel_noise`` (0 if no rng)."""
    sigma = rig.pixel_noise if noise is None else float(noise)
    out = []
    for which in ("left", "right"):
        img = render_camera(scene, pose, pan, tilt, which, rig, settings)
        out.append(add_noise(img, sigma if rng is not None else 0.0, rng))
    return out[0], out[1]


# ----------------------------------------------------------------------------------------------
# projection and truth

def to_head(points_map: np.ndarray, pose, pan: float) -> np.ndarray:
    """(n, 2) map points -> (n, 2) head optical (X right, Z forward) relative to the head centre."""
    fwd, rgt = head_axes(pose, pan)
    p = np.asarray(points_map, dtype=float).reshape(-1, 2) - np.asarray(pose[:2], dtype=float)
    return np.column_stack([p @ rgt, p @ fwd])


def map_to_base(points_map: np.ndarray, pose) -> np.ndarray:
    """(n, 2) map points -> base_link (x forward, y left)."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    p = np.asarray(points_map, dtype=float).reshape(-1, 2) - np.asarray(pose[:2], dtype=float)
    return np.column_stack([c * p[:, 0] + s * p[:, 1], -s * p[:, 0] + c * p[:, 1]])


def level_columns(XZ: np.ndarray, rig: Rig):
    """Level-image x (relative to c_x) in the left and right camera of head points (n, 2) (X, Z)."""
    X, Z = XZ[:, 0], XZ[:, 1]
    return rig.f * (X + rig.d) / Z, rig.f * (X - rig.d) / Z


@dataclass(frozen=True)
class TruthVertical:
    """A vertical edge both cameras see. Columns are level-image columns (u = x + c_x; equal to the
    raw image columns when tilt = 0). Greys and contrast are noiseless, in the left image."""

    owner: str
    map_xy: tuple            # (x, y) [m] in map (round posts: where the two silhouette rays meet)
    base_xy: tuple           # (x, y) [m] in base_link
    column_left: float
    column_right: float
    grey_left: float         # grey just left of the edge
    grey_right: float        # grey just right of the edge
    contrast: float          # grey_right - grey_left
    depth: float             # Z [m] in the head frame


def _rows_visible(scene: Scene, XZ, rig: Rig, tilt: float, margin: float) -> float:
    """Image length [px] inside the (tilted) image of the vertical at XZ (X, Z) in one camera's frame."""
    z = np.linspace(0.0, scene.ceiling, 240)
    X, Z = XZ
    P = np.column_stack([np.full_like(z, X), rig.head_height - z, np.full_like(z, Z)])  # level optical
    Pt = P @ tilt_rotation(tilt)            # tilted coords = R^T p  (row vectors: p R)
    ok = Pt[:, 2] > 1e-6
    u = rig.f * Pt[ok, 0] / Pt[ok, 2] + rig.cx
    v = rig.f * Pt[ok, 1] / Pt[ok, 2] + rig.cy
    inside = (u >= margin) & (u <= rig.width - 1 - margin) & (v >= 0) & (v <= rig.height - 1)
    if not np.any(inside):
        return 0.0
    return float(v[inside].max() - v[inside].min())


def truth_verticals(scene: Scene, pose, pan: float, tilt: float, rig: Rig,
                    settings: RenderSettings) -> list[TruthVertical]:
    """The vertical edges both cameras see in this view (noiseless truth).

    A candidate (scene.verticals, plus each round post's silhouettes, where the left and right
    tangent rays meet) counts when, in both cameras: it is in front, unoccluded, at least
    ``truth_min_rows`` px long inside the image and ``truth_margin_px`` from its sides, and the
    shaded grey 2 px either side of it differs by at least ``truth_min_contrast``.
    """
    fwd, rgt = head_axes(pose, pan)
    cl, cr = camera_centres(pose, pan, rig)
    cands: list[tuple[str, np.ndarray, int]] = [(o, v, -1) for o, v in zip(scene.vertical_owner, scene.verticals)]
    for k, (px, py, r) in enumerate(scene.posts):
        pts = []
        for c in (cl, cr):
            dv = np.array([px, py]) - c
            dist = np.hypot(*dv)
            if dist <= r:
                break
            a = math.asin(r / dist)
            base = math.atan2(dv[1], dv[0])
            pts.append([(c, base + a), (c, base - a)])      # ccw (viewer's left) / cw (right) tangent
        if len(pts) < 2:
            continue
        for side, name in ((0, "left"), (1, "right")):
            (c1, a1), (c2, a2) = pts[0][side], pts[1][side]
            d1 = np.array([math.cos(a1), math.sin(a1)])
            d2 = np.array([math.cos(a2), math.sin(a2)])
            A = np.column_stack([d1, -d2])
            if abs(np.linalg.det(A)) < 1e-12:
                continue
            t = np.linalg.solve(A, c2 - c1)
            cands.append((f"{scene.post_owner[k]}.silhouette_{name}", c1 + t[0] * d1, k))
    out: list[TruthVertical] = []
    dx = 2.0 / rig.f
    for owner, p, post in cands:
        XZ = to_head(p, pose, pan)[0]
        if XZ[1] < 0.05:
            continue
        xl, xr = (v[0] for v in level_columns(XZ[None, :], rig))
        ok = True
        greys = []
        for c, x in ((cl, xl), (cr, xr)):
            if post >= 0:
                # silhouette: the tangent ray grazes the post itself; only others may occlude
                dvec = fwd + (x / rig.f) * rgt
                t, _, _, _ = cast_rays(scene, c, dvec[None, :], settings.light_azimuth, settings.ambient,
                                       exclude_post=post)
                dist = float(np.hypot(*(np.array(scene.posts[post][:2]) - c)))
                if t[0] < math.sqrt(max(dist ** 2 - scene.posts[post][2] ** 2, 0.0)) / np.hypot(*dvec) - 1e-6:
                    ok = False
                    break
            else:
                dvec = p - c
                Zc = float(dvec @ fwd)
                t, _, _, _ = cast_rays(scene, c, (dvec / Zc)[None, :], settings.light_azimuth, settings.ambient)
                if t[0] < Zc * (1.0 - 1e-7) - 1e-7:
                    ok = False
                    break
            side = np.array([fwd + (x / rig.f - dx) * rgt, fwd + (x / rig.f + dx) * rgt])
            _, g, _, _ = cast_rays(scene, c, side, settings.light_azimuth, settings.ambient)
            g = np.where(np.isfinite(g), g, settings.ceiling_grey)
            if abs(g[1] - g[0]) < settings.truth_min_contrast:
                ok = False
                break
            if _rows_visible(scene, (XZ[0] + (rig.d if c is cl else -rig.d), XZ[1]), rig, tilt,
                             settings.truth_margin_px) < settings.truth_min_rows:
                ok = False
                break
            greys.append(g)
        if not ok:
            continue
        b = map_to_base(p, pose)[0]
        gl = greys[0]
        out.append(TruthVertical(owner=owner, map_xy=(float(p[0]), float(p[1])), base_xy=(float(b[0]), float(b[1])),
                                 column_left=float(xl + rig.cx), column_right=float(xr + rig.cx),
                                 grey_left=float(gl[0]), grey_right=float(gl[1]),
                                 contrast=float(gl[1] - gl[0]), depth=float(XZ[1])))
    return out
