"""One stereo pair -> vertical edges with covariance in base_link. Pure (numpy + OpenCV).

Steps: (1) de-tilt: when |tilt| >= ``detilt_min_tilt`` both images are warped to a level virtual
camera (same f, rotation about the baseline axis, K R K^-1, bilinear), over a window covering the
tilted view, with a validity mask; vertical world edges are then image columns again. Below the
threshold the image is used as is and |tilt| is added in quadrature to the tilt sigma.
(2) edges per image (edges.py); (3) correspondence (matching.py); (4) triangulation and covariance
in the head frame, then into base_link through the pan angle with the head's angular sigmas
(triangulation.py). Columns reported are level-image columns u = x + c_x.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from functools import lru_cache

import cv2
import numpy as np

from .edges import EdgeSettings, Edges, detect_edges
from .matching import MatchSettings, match_edges
from .triangulation import covariance, head_to_base, triangulate


@dataclass(frozen=True)
class CameraModel:
    """Rectified pair intrinsics: focal length f [px], principal point, size, baseline 2d [m]."""

    f: float
    cx: float
    cy: float
    width: int
    height: int
    baseline: float

    def __post_init__(self):
        if not (self.f > 0 and self.baseline > 0 and self.width > 0 and self.height > 0):
            raise ValueError(f"bad camera model {self}")


@dataclass(frozen=True)
class StereoSettings(EdgeSettings, MatchSettings):
    """Every parameter of the stereo core (edges + matching + head), flat for declare_settings."""

    detilt_min_tilt: float = field(default=0.005, metadata={"description": "below this |tilt| [rad] images are not de-tilted"})
    sigma_pan: float = field(default=-1.0, metadata={"description": "pan sigma [rad]; < 0: robot.yaml pan_tilt.angle_sigma"})
    sigma_tilt: float = field(default=-1.0, metadata={"description": "tilt sigma [rad]; < 0: robot.yaml pan_tilt.angle_sigma"})
    min_extent_fraction: float = field(default=0.6, metadata={"description": "least fraction of the visible rows between horizon and floor line a matched edge must cover (2.5-D check; 0 disables)"})
    head_x: float = field(default=0.0, metadata={"description": "pan axis x in base_link [m]"})
    head_y: float = field(default=0.0, metadata={"description": "pan axis y in base_link [m]"})

    def __post_init__(self):
        EdgeSettings.__post_init__(self)
        MatchSettings.__post_init__(self)
        if self.detilt_min_tilt < 0:
            raise ValueError("detilt_min_tilt must be >= 0")

    def edge(self) -> EdgeSettings:
        return EdgeSettings(**{f.name: getattr(self, f.name) for f in fields(EdgeSettings)})

    def match(self) -> MatchSettings:
        return MatchSettings(**{f.name: getattr(self, f.name) for f in fields(MatchSettings)})


@dataclass
class StereoEdges:
    """Result of one pair, arrays of length n (base_link unless said)."""

    xy: np.ndarray            # (n, 2) [m] base_link
    cov: np.ndarray           # (n, 2, 2) [m^2]
    head_xz: np.ndarray       # (n, 2) [m] head frame (X right, Z forward)
    column_left: np.ndarray   # level-image columns [px]
    column_right: np.ndarray
    sigma_px: np.ndarray      # (n,) rms of the two image sigmas
    left: Edges               # the matched left edges (subset, in match order)
    right: Edges
    row_offset: float         # level-window row of image row 0 minus ... (see level_window)
    n_left: int = 0
    n_right: int = 0

    def __len__(self) -> int:
        return len(self.xy)


def level_window(cam: CameraModel, tilt: float):
    """:func:`level_window_exact` at tilt rounded to 1e-4 rad (cached; the rounding, <= 5e-5 rad,
    is far below the head encoder's sigma)."""
    return _level_window_cached(cam, round(float(tilt), 4))


@lru_cache(maxsize=64)
def _level_window_cached(cam: CameraModel, tilt: float):
    return level_window_exact(cam, tilt)


def level_window_exact(cam: CameraModel, tilt: float):
    """Maps (map_x, map_y) (H', W') for cv2.remap from the tilted image to a level window, and
    (x0, y0): level coordinates (relative to the principal point) of window pixel (0, 0).

    Tilt > 0 looks down: a tilted-camera ray r_t maps to the level ray R r_t with
    R = [[1, 0, 0], [0, c, s], [0, -s, c]].
    """
    c, s = math.cos(tilt), math.sin(tilt)
    R = np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])
    f = cam.f
    W, H = cam.width, cam.height
    u = np.concatenate([np.arange(W), np.full(H, W - 1), np.arange(W), np.zeros(H)]).astype(float)
    v = np.concatenate([np.zeros(W), np.arange(H), np.full(W, H - 1), np.arange(H)]).astype(float)
    ray = np.column_stack([(u - cam.cx) / f, (v - cam.cy) / f, np.ones_like(u)]) @ R.T
    xl, yl = f * ray[:, 0] / ray[:, 2], f * ray[:, 1] / ray[:, 2]
    x0, x1 = math.floor(xl.min()), math.ceil(xl.max())
    y0, y1 = math.floor(yl.min()), math.ceil(yl.max())
    X, Y = np.meshgrid(np.arange(x0, x1 + 1, dtype=float), np.arange(y0, y1 + 1, dtype=float))
    rt = np.stack([X / f, Y / f, np.ones_like(X)], axis=-1) @ R      # R^T r_l (row vectors)
    mx = (f * rt[..., 0] / rt[..., 2] + cam.cx).astype(np.float32)
    my = (f * rt[..., 1] / rt[..., 2] + cam.cy).astype(np.float32)
    return mx, my, float(x0), float(y0)


def process_pair(left: np.ndarray, right: np.ndarray, cam: CameraModel, pan: float, tilt: float,
                 settings: StereoSettings = StereoSettings(), angle_sigma: float = 0.0,
                 head_height: float = 0.0) -> StereoEdges:
    """Vertical edges of a rectified pair (H, W) grey images at head angles (pan, tilt) [rad].

    ``angle_sigma`` [rad] the head encoders' sigma (unless the settings give sigma_pan/sigma_tilt);
    ``head_height`` [m] the optical centres above the floor, for the extent check: a vertical at
    depth Z runs in the level image through the horizon (y = 0) down to the floor line
    y = f h / Z, so a matched run must cover ``min_extent_fraction`` of that span where it is
    visible (>= 10 rows); fragments of floor or ceiling lines do not (h <= 0 disables).
    """
    s = settings
    sig_pan = angle_sigma if s.sigma_pan < 0 else s.sigma_pan
    sig_tilt = angle_sigma if s.sigma_tilt < 0 else s.sigma_tilt
    if abs(tilt) >= s.detilt_min_tilt:
        mx, my, x0, y0 = level_window(cam, tilt)
        ones = np.ones(left.shape, dtype=np.uint8)
        valid = cv2.remap(ones, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0) > 0
        valid = cv2.erode(valid.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        imgs = [cv2.remap(im, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE) for im in (left, right)]
        height = mx.shape[0]
    else:
        sig_tilt = math.hypot(sig_tilt, tilt)
        x0, y0 = -cam.cx, -cam.cy
        imgs = [left, right]
        valid = None
        height = cam.height
    es = s.edge()
    L = detect_edges(imgs[0], es, valid)
    R = detect_edges(imgs[1], es, valid)
    d = cam.baseline / 2.0
    pairs = match_edges(L, R, cam.f, d, s.match(), height)
    il = np.array([p[0] for p in pairs], dtype=int)
    ir = np.array([p[1] for p in pairs], dtype=int)
    if head_height > 0 and s.min_extent_fraction > 0 and len(il):
        Zm = 2.0 * d * cam.f / (L.column[il] - R.column[ir])
        keep = np.ones(len(il), dtype=bool)
        vis_top = max(0.0, y0)                    # level rows of the window (relative to c_y)
        vis_bot = y0 + height - 1
        for k, (i, j) in enumerate(zip(il, ir)):
            a, b = vis_top, min(cam.f * head_height / Zm[k], vis_bot)
            if valid is not None:                 # the valid rows of the window at this column
                col = valid[:, int(round(min(max(L.column[i], 0), valid.shape[1] - 1)))]
                rows = np.nonzero(col)[0]
                if len(rows) == 0:
                    continue
                a, b = max(a, rows[0] + y0), min(b, rows[-1] + y0)
            if b - a < 10.0:
                continue
            for E, m in ((L, i), (R, j)):
                cover = min(E.row_bottom[m] + y0, b) - max(E.row_top[m] + y0, a)
                if cover < s.min_extent_fraction * (b - a):
                    keep[k] = False
        il, ir = il[keep], ir[keep]
    Lm, Rm = _subset(L, il), _subset(R, ir)
    xl = Lm.column + x0          # relative to the principal point
    xr = Rm.column + x0
    X, Z = triangulate(xl, xr, cam.f, d)
    XZ = np.column_stack([X, Z])
    C = covariance(xl, xr, cam.f, d, Lm.sigma, Rm.sigma)
    y_row = 0.5 * (Lm.row_top + Lm.row_bottom) + y0
    xy, Cb = head_to_base(XZ, C, pan, (s.head_x, s.head_y), sig_pan, sig_tilt, y_row, cam.f)
    return StereoEdges(xy=xy, cov=Cb, head_xz=XZ, column_left=xl + cam.cx, column_right=xr + cam.cx,
                       sigma_px=np.sqrt(0.5 * (Lm.sigma ** 2 + Rm.sigma ** 2)), left=Lm, right=Rm,
                       row_offset=y0 + cam.cy, n_left=len(L), n_right=len(R))


def _subset(E: Edges, idx: np.ndarray) -> Edges:
    return Edges(column=E.column[idx], sigma=E.sigma[idx], row_top=E.row_top[idx], row_bottom=E.row_bottom[idx],
                 polarity=E.polarity[idx], contrast=E.contrast[idx], grey_left=E.grey_left[idx],
                 grey_right=E.grey_right[idx], strength=E.strength[idx], crowded=E.crowded[idx], noise=E.noise)
