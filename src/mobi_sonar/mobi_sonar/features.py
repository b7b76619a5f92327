"""Sonar interpretation: a scan's readings become uncertain geometric features (paper §4.3, Figs 7-8;
SCIENCE.md §5). Pure module: numpy only, no rclpy, no message types.

Everything is 2-D in the *scan frame* (the frame the scan was taken in: base_link at its start, or
odom) [m, rad]. A reading ``i`` is sensor ``k`` fired at robot pose ``p_i = (x, y, phi)`` (with
covariance ``P_i``); the sensor sits at ``S_i = p_i.xy + m (cos b_i, sin b_i)`` on the ring of
mount radius ``m`` with its axis at bearing ``b_i = phi_i + a_k`` and reads range ``r_i``
(REP-117: +inf no echo, -inf closer than the minimum, NaN invalid). Range noise is
``sigma_i = max(sigma_rel r_i, sigma_min)``.

The steps, each a function below:

1. **Bearing groups.** Readings are sorted by bearing and cut where consecutive bearings differ by
   more than ``group_tol``; a group's range is the median of its finite readings, and a reading is
   *consistent* with its group when within ``consistency_sigma`` sigma of that median.
2. **Regions of constant depth** (Leonard & Durrant-Whyte). Consecutive groups (around the circle)
   whose ranges differ by less than ``depth_tol_sigma`` sigma (plus the ring's own geometry) form a
   region; regions of at least ``min_region_groups`` groups are kept. A specular plane echoes only
   while its normal lies inside the cone, and a dihedral only while its vertex does: either makes a
   region about one beam (2h = 30 deg) wide. A rough wall makes a wider one.
3. **Two hypotheses per region**, each a weighted least-squares fit (Gauss-Newton) to its
   consistent readings, combined with what the region's angular edges say:

   * *plane* ``n(alpha) . x = rho``: every reading is tangent to it, ``r_i = rho - n(alpha) . S_i``
     (the orthogonal distance from the sensor; the axis points of a specular wall lie on an arc, so
     a line is fitted to the tangency condition, not to the axis points). The normal must lie
     inside the cone of every reading of the region and outside those of its neighbours: ``alpha``
     has a uniform prior over ``[b_max - h, b_min + h]`` widened by the bearing spacing, used as a
     Gaussian of the same mean and variance;
   * *corner* ``V``: ``r_i = |V - S_i|``, with the same prior on the direction of ``V``.

   Covariances come from the range noise (``(J^T W J)^-1`` with the prior) plus the robot pose
   covariance, propagated through the Jacobian of the fit with respect to a common pose error of
   the region's readings (they are strongly correlated along one scan).
4. **Plane or corner** (:func:`_classify`). The ranges decide near walls: the ring's offset from
   the turning centre makes a plane's and a corner's ranges differ by up to m^2 sin^2 h / 2D
   (:func:`curvature_test`; < -``curvature_chi2`` certifies a wall). A region wider than a beam by
   ``beam_width_slack`` is a rough wall unless its ranges look like a point's (a small rough
   object); narrower, a convex edge or a post (left to chord patches); a fit whose direction the
   ranges pull more than ``prior_gate`` sigma off the bearings is a mixture. Context: a one-beam
   region antiparallel to a certified wall is the hall's other side; a vertex ``recess_min`` ..
   ``recess_max`` behind a certified (or known) wall, seen more than a half beam off its normal, is a
   door's recess corner and is refitted with that prior; beyond ``edge_reach`` (where a convex edge
   is too weak to fill a beam) a vertex on such a wall's line, placed across it within
   ``meet_sigma``, is a corner of that wall (another face meeting it, or a recess: refitted with
   ``-recess_front`` .. ``recess_max``); two one-beam lines meeting at a third
   region's vertex, between their normals, are two walls and their corner. A region whose ranges
   lean to a point (> ``lean_chi2``) is never made a wall by context, and a vertex behind a certified
   wall is an image (a ghost). Everything else stays *ambiguous*: a line with ``may_be_corner`` and
   a corner candidate, until a second viewpoint decides (:func:`resolve_two_views`,
   :func:`combine_views`).
   Last, a region made a wall is none when its readings fit the wall with a reduced chi2 above
   ``misfit_chi2r`` and above the 99.9 % point of chi2/dof for their number (:func:`chi2r_bound`):
   two faces at nearly one range (a jamb and the wall beside it).
5. **Specular and multipath readings.** A reading whose whole cone arc at its range lies more than
   ``recess_max`` behind a certified or known wall, where either its mirror image lands on something
   seen directly (the image-source test) or the axis meets the wall within ``mirror_reach`` of where
   it was seen (``map_mirror_reach`` for a known wall), came back by a mirror: a double bounce. A
   one-beam region behind a wall whose vertex passes that test, more than ``recess_max`` behind the
   wall across it (not only along the axis: a vertex seen nearly along the wall lies far past it
   along the axis), is specular as a whole. A map's wall (split at its doors, its extent known)
   mirrors only when every path of the cone meets it: an edge of the cone past its end or through
   a door could bring a direct echo back.
6. **Free space.** A star polygon around the turning centre through only what echo paths certify:
   the feet of a wall's readings, a corner's vertex (an undecided one within 3 m), each pulled in by
   3 sigma + 3 cm (a foot by its own reading's range noise when that is larger than the line's);
   elsewhere the robot's body.
7. **Chord patches.** Every remaining finite reading becomes a Gaussian on its axis at its range:
   sigma along the axis = the range noise, along the chord ``r sin(h) / sqrt(3)`` (SCIENCE.md §5).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Sequence

import numpy as np

__all__ = ["InterpretSettings", "Ring", "ScanData", "Region", "Line", "Corner", "Features",
           "interpret", "prepare", "bearing_groups", "regions", "fit_plane", "fit_corner",
           "chord_patch", "resolve_two_views", "combine_views", "walls_in_frame", "lines_to_frame",
           "map_walls_in_scan", "line_to_frame", "point_to_frame", "Rejected"]

_TWO_PI = 2.0 * math.pi


def _wrap(a):
    return (np.asarray(a, float) + math.pi) % _TWO_PI - math.pi


@dataclass(frozen=True)
class InterpretSettings:
    """Parameters of the sonar interpreter (see the module docstring for each step)."""

    sigma_rel: float = field(default=0.01, metadata={"description": "range noise sigma as a fraction of the reading (Polaroid: 1 %)"})
    sigma_min: float = field(default=0.003, metadata={"description": "floor on the range noise sigma [m]"})
    group_tol: float = field(default=math.radians(1.5), metadata={"description": "bearings closer than this are one group [rad]"})
    consistency_sigma: float = field(default=3.0, metadata={"description": "a reading within this many sigma of its group's median is consistent"})
    depth_tol_sigma: float = field(default=3.0, metadata={"description": "neighbouring groups within this many sigma continue a region"})
    min_region_groups: int = field(default=3, metadata={"description": "fewest bearing groups in a region of constant depth"})
    beam_width_slack: float = field(default=math.radians(12.0), metadata={"description": "a region wider than one beam by more than this is a wall [rad]"})
    recess_max: float = field(default=0.25, metadata={"description": "a vertex up to this far behind a wall line is a corner of it [m]"})
    recess_front: float = field(default=0.05, metadata={"description": "a vertex where two walls meet may lie this far in front of them [m]"})
    recess_min: float = field(default=0.02, metadata={"description": "a door's recess corner lies at least this far behind its wall (a jamb's convex edge lies on it) [m]"})
    parallel_tol: float = field(default=math.radians(6.0), metadata={"description": "two walls across the robot this close to parallel make a hall [rad]"})
    mirror_margin_sigma: float = field(default=3.0, metadata={"description": "a reading beyond a wall by more than this many sigma (plus 2 cm) is specular"})
    mirror_reach: float = field(default=2.0, metadata={"description": "a wall line counts as a mirror this far beyond its seen extent [m]"})
    map_mirror_reach: float = field(default=0.5, metadata={"description": "the same for a known wall (map_lines: seen from elsewhere) [m]"})
    multipath_gate: float = field(default=0.15, metadata={"description": "image-source test: a double bounce reads within this of a plane or corner seen in the mirror [m]"})
    min_fit_readings: int = field(default=4, metadata={"description": "fewest consistent readings to fit a region"})
    cone_trim: bool = field(default=True, metadata={"description": "refit each wall to its plane echoes: the readings whose axis lies within h + cone_margin (+ 2 sigma of its alpha) of its normal"})
    cone_margin: float = field(default=0.0, metadata={"description": "see cone_trim [rad]"})
    max_iterations: int = field(default=10, metadata={"description": "Gauss-Newton iterations of a fit"})
    curvature_chi2: float = field(default=6.0, metadata={"description": "|chi2(plane) - chi2(corner)| that decides a one-beam region by its ranges alone"})
    prior_gate: float = field(default=3.0, metadata={"description": "a fit whose direction the ranges pull more than this many sigma from the region's bearings is a mixture [sigma]"})
    misfit_chi2r: float = field(default=1.7, metadata={
        "description": "a plane fit whose readings' reduced chi2 exceeds this (or, for a small region, the 99.9 % "
                       "point of chi2/dof for its readings) is a mixture of faces (a jamb and the wall beside it), "
                       "never a wall: above every single face of the experiment's seeds 1-100 (at most 1.6, "
                       "docs/sonar.md)"})
    corner_cov_inflation: float = field(default=1.25, metadata={"description": "a vertex fit's covariance from the ranges and the direction prior, times this: the linearised uniform prior is overconfident by about a quarter (measured, docs/sonar.md)"})
    mutual_support: bool = field(default=False, metadata={"description": "a one-beam line hosting another region's vertex as a recess makes both (wall, corner); off: measured worse (corner precision 0.78 vs 0.92 over 16 seeds)"})
    lean_chi2: float = field(default=1.0, metadata={"description": "a region whose ranges favour a point by more than this is never made a wall by context"})
    edge_reach: float = field(default=1.5, metadata={
        "description": "beyond this range a convex edge's diffraction is too weak to fill a beam, so a one-beam region "
                       "whose vertex lies on a certain wall's line is a concave corner of it (another face meeting it, or a "
                       "recess behind it) [m]; 0: never (recess corners only)"})
    meet_sigma: float = field(default=0.10, metadata={
        "description": "such a vertex is taken as on the wall's line only when the scan places it across the line within "
                       "this sigma [m]: seen along the wall (at grazing incidence) it could as well lie behind it (a mirror "
                       "image, a far wall's foot)"})

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("mutual_support", "cone_trim"):
                if not isinstance(v, bool):
                    raise ValueError(f"{f.name}: must be a bool, got {v!r}")
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{f.name}: must be a finite number, got {v!r}")
            if v < 0:
                raise ValueError(f"{f.name}: must be >= 0, got {v!r}")
        if self.sigma_rel <= 0 and self.sigma_min <= 0:
            raise ValueError("sigma_rel, sigma_min: one of them must be > 0")
        if int(self.min_region_groups) < 2:
            raise ValueError("min_region_groups: must be >= 2")


@dataclass(frozen=True)
class Ring:
    """The sonar ring of the robot description: sensor k's axis at ``angles[k]`` in base_link, on a
    circle of ``mount_radius`` [m], cone half angle ``half_angle`` [rad], ranges [m]."""

    angles: np.ndarray
    mount_radius: float
    half_angle: float
    min_range: float
    max_range: float

    @classmethod
    def from_robot(cls, robot: dict) -> "Ring":
        s = robot["sonar"]
        n = int(s["count"])
        ang = np.array([float(s["first_angle"]) + _TWO_PI * k / n for k in range(n)])
        return cls(angles=ang, mount_radius=float(s["mount_radius"]), half_angle=0.5 * float(s["field_of_view"]),
                   min_range=float(s["min_range"]), max_range=float(s["max_range"]))

    @property
    def count(self) -> int:
        return len(self.angles)


class Rejected(ValueError):
    """A reading (or a scan) the interpreter refuses; ``reason`` is a short counter key."""

    def __init__(self, reason: str, text: str):
        super().__init__(text)
        self.reason = reason


@dataclass
class ScanData:
    """The accepted readings of one scan, as arrays (N = readings kept).

    index: position of each reading in the scan as received (features refer to these);
    sensor, bearing, range; pose (N, 3) and pose_cov (N, 3, 3) of base_link in the scan frame;
    origin (N, 2) the sensor positions; sigma (N,) range noise [m]."""

    index: np.ndarray
    sensor: np.ndarray
    bearing: np.ndarray
    range: np.ndarray
    pose: np.ndarray
    pose_cov: np.ndarray
    origin: np.ndarray
    sigma: np.ndarray
    rejected: dict

    def __len__(self) -> int:
        return len(self.index)


def prepare(sensor, bearing, rng, pose, pose_cov, ring: Ring, settings: InterpretSettings,
            bearing_tol: float = math.radians(2.0)) -> ScanData:
    """Check and arrange the readings of one scan. Refused readings are counted in ``rejected``
    (reason -> count) and left out; a scan without a single usable reading is still a ScanData.

    sensor (N,) ints; bearing (N,) [rad] axis in the scan frame; rng (N,) [m] REP-117;
    pose (N, 3) base_link in the scan frame; pose_cov (N, 3, 3) or None (zeros)."""
    sensor = np.asarray(sensor).reshape(-1)
    n = len(sensor)
    bearing = np.asarray(bearing, float).reshape(-1)
    r = np.asarray(rng, float).reshape(-1)
    pose = np.asarray(pose, float).reshape(-1, 3) if n else np.zeros((0, 3))
    if pose_cov is None:
        pose_cov = np.zeros((n, 3, 3))
    pose_cov = np.asarray(pose_cov, float).reshape(-1, 3, 3) if n else np.zeros((0, 3, 3))
    if not (len(bearing) == len(r) == len(pose) == len(pose_cov) == n):
        raise Rejected("shape", f"scan arrays differ in length: sensor {n}, bearing {len(bearing)}, "
                                f"range {len(r)}, pose {len(pose)}, pose_cov {len(pose_cov)}")
    rejected: dict = {}

    def drop(mask, reason):
        c = int(np.count_nonzero(mask & keep))
        if c:
            rejected[reason] = rejected.get(reason, 0) + c
        return keep & ~mask

    keep = np.ones(n, bool)
    bad_sensor = np.array([not (isinstance(k, (int, np.integer)) and 0 <= int(k) < ring.count) for k in sensor], bool) \
        if n else np.zeros(0, bool)
    keep = drop(bad_sensor, "bad_sensor")
    keep = drop(~np.all(np.isfinite(pose), axis=1), "missing_pose")
    cov_ok = np.all(np.isfinite(pose_cov.reshape(n, 9)), axis=1) & np.all(
        np.diagonal(pose_cov, axis1=1, axis2=2) >= 0, axis=1)
    keep = drop(~cov_ok, "bad_pose_covariance")
    keep = drop(~np.isfinite(bearing), "bad_bearing")
    keep = drop(np.isnan(r), "nan_range")
    # REP-117: +inf / -inf are readings (no echo, too close), not errors; a finite range outside
    # [min, max] or a negative one is out of the sensor's order and refused
    finite = np.isfinite(r)
    keep = drop(finite & ((r < ring.min_range - 1e-9) | (r > ring.max_range + 1e-9)), "range_out_of_limits")
    # the bearing must be that of sensor k at the pose (a wrong frame or sensor index shows here)
    ks = np.where(bad_sensor, 0, sensor.astype(int)) if n else np.zeros(0, int)
    expect = pose[:, 2] + ring.angles[ks] if n else np.zeros(0)
    keep = drop(np.abs(_wrap(bearing - expect)) > bearing_tol, "bearing_mismatch")
    idx = np.nonzero(keep)[0]
    p = pose[idx]
    b = _wrap(bearing[idx])
    origin = p[:, :2] + ring.mount_radius * np.column_stack([np.cos(b), np.sin(b)])
    rr = r[idx]
    sig = np.maximum(settings.sigma_rel * np.where(np.isfinite(rr), rr, 0.0), settings.sigma_min)
    return ScanData(index=idx, sensor=sensor[idx].astype(int), bearing=b, range=rr, pose=p,
                    pose_cov=pose_cov[idx], origin=origin, sigma=sig, rejected=rejected)


# ----------------------------------------------------------------------------------------------
# bearing groups and regions of constant depth

@dataclass
class Group:
    bearing: float           # circular mean of its readings [rad]
    members: np.ndarray      # indices into ScanData
    range: float             # median of the finite readings (inf when none)
    consistent: np.ndarray   # members within consistency_sigma of the median


def bearing_groups(scan: ScanData, s: InterpretSettings) -> list[Group]:
    """Readings clustered by bearing (sorted counter-clockwise from -pi)."""
    if not len(scan):
        return []
    order = np.argsort(scan.bearing, kind="stable")
    b = scan.bearing[order]
    cuts = np.nonzero(np.diff(b) > s.group_tol)[0] + 1
    parts = np.split(order, cuts)
    # join the last and first parts across +-pi
    if len(parts) > 1 and (b[0] + _TWO_PI - b[-1]) <= s.group_tol:
        parts[0] = np.concatenate([parts[-1], parts[0]])
        parts = parts[:-1]
    out = []
    for m in parts:
        br = scan.bearing[m]
        mean = math.atan2(float(np.mean(np.sin(br))), float(np.mean(np.cos(br))))
        r = scan.range[m]
        fin = np.isfinite(r)
        if fin.any():
            med = float(np.median(r[fin]))
            sig = max(s.sigma_rel * med, s.sigma_min)
            cons = m[fin & (np.abs(r - med) <= s.consistency_sigma * sig)]
        else:
            med, cons = math.inf, m[:0]
        out.append(Group(mean, m, med, cons))
    out.sort(key=lambda g: g.bearing)
    return out


@dataclass
class Region:
    """A region of constant depth: consecutive bearing groups (indices into the group list)."""

    groups: list
    readings: np.ndarray        # consistent readings of its groups (indices into ScanData)
    b_min: float                # first and last bearing, counter-clockwise [rad] (b_max may exceed pi)
    b_max: float
    spacing: float              # typical bearing spacing at its edges [rad]
    outer: "Region | None" = None   # for the core window of a wide region: the whole region

    @property
    def width(self) -> float:
        return self.b_max - self.b_min + self.spacing

    @property
    def mid(self) -> float:
        return 0.5 * (self.b_min + self.b_max)


def _gap(a: float, b: float) -> float:
    """Counter-clockwise angle from a to b in [0, 2 pi)."""
    return (b - a) % _TWO_PI


def regions(groups: list[Group], scan: ScanData, ring: Ring, s: InterpretSettings) -> list[Region]:
    """Maximal circular runs of groups with finite, mutually continuous ranges."""
    n = len(groups)
    if n < s.min_region_groups:
        return []
    spacing = float(np.median([_gap(groups[i].bearing, groups[(i + 1) % n].bearing) for i in range(n)]))
    max_gap = 1.6 * spacing + 1e-9

    def link(i: int) -> bool:      # does group i continue into group i+1?
        a, b = groups[i], groups[(i + 1) % n]
        if not (math.isfinite(a.range) and math.isfinite(b.range)) or not len(a.consistent) or not len(b.consistent):
            return False
        if _gap(a.bearing, b.bearing) > max_gap:
            return False
        sig = max(s.sigma_rel * max(a.range, b.range), s.sigma_min)
        # the ring's own geometry: a plane's range changes by up to m sin(h) per radian of rotation
        slack = ring.mount_radius * math.sin(ring.half_angle) * _gap(a.bearing, b.bearing)
        return abs(a.range - b.range) <= s.depth_tol_sigma * sig * math.sqrt(2) + slack

    links = [link(i) for i in range(n)]
    runs: list[list[int]] = []
    if all(links):
        runs = [list(range(n))]
    else:
        start = next(i for i in range(n) if not links[i - 1])   # a group not continued from before
        cur: list[int] = []
        for j in range(n):
            i = (start + j) % n
            ok = math.isfinite(groups[i].range) and len(groups[i].consistent) > 0
            if cur and links[cur[-1]] and ok:
                cur.append(i)
            else:
                if cur:
                    runs.append(cur)
                cur = [i] if ok else []
        if cur:
            runs.append(cur)
    out = []
    for run in runs:
        if len(run) < s.min_region_groups:
            continue
        b0 = groups[run[0]].bearing
        b1 = b0 + sum(_gap(groups[run[k]].bearing, groups[run[k + 1]].bearing) for k in range(len(run) - 1))
        reads = np.concatenate([groups[i].consistent for i in run])
        out.append(Region(groups=run, readings=reads, b_min=b0, b_max=b1, spacing=spacing))
    return out


def core_window(region: Region, groups: list[Group], ring: Ring) -> Region:
    """The one-beam window of a wide region with the shortest ranges: where a rough face's normal
    lies (off-normal its echoes come from the cone's edge, farther). The fit uses this core; the
    whole region is kept as ``outer``."""
    m = max(2, int(round(2 * ring.half_angle / region.spacing)) + 1)
    gs = region.groups
    if len(gs) <= m:
        return region
    rng = [groups[g].range for g in gs]
    sums = [sum(rng[i:i + m]) for i in range(len(gs) - m + 1)]
    i0 = int(np.argmin(sums))
    win = gs[i0:i0 + m]
    b0 = region.b_min + sum(_gap(groups[gs[k]].bearing, groups[gs[k + 1]].bearing) for k in range(i0))
    b1 = b0 + sum(_gap(groups[win[k]].bearing, groups[win[k + 1]].bearing) for k in range(len(win) - 1))
    reads = np.concatenate([groups[g].consistent for g in win])
    return Region(groups=win, readings=reads, b_min=b0, b_max=b1, spacing=region.spacing, outer=region)


# ----------------------------------------------------------------------------------------------
# the two hypotheses of a region

@dataclass
class Line:
    """A wall in normal form ``x cos(alpha) + y sin(alpha) = rho`` (the scan frame), with the 2x2
    covariance of (rho, alpha), the seen extent (start, end points) and its readings."""

    rho: float
    alpha: float
    cov: np.ndarray
    start: np.ndarray
    end: np.ndarray
    readings: np.ndarray
    rms: float
    residuals: np.ndarray = None
    used: np.ndarray = None          # indices into ScanData of the readings fitted
    may_be_corner: bool = False
    region: int = -1
    prior_z: float = 0.0             # how far the ranges pulled alpha from the region's bearings [sigma]
    chi2r: float = 0.0               # the fitted readings' reduced chi2 (their residuals over their range noise)
    mirror_reach: float | None = None   # a known wall whose extent is all it can mirror beyond (plus this) [m]


@dataclass
class Corner:
    """A dihedral vertex (2,) with its 2x2 covariance; ``ambiguous`` when it may be a wall instead."""

    point: np.ndarray
    cov: np.ndarray
    readings: np.ndarray
    residuals: np.ndarray = None
    used: np.ndarray = None
    ambiguous: bool = False
    region: int = -1
    prior_z: float = 0.0             # how far the ranges pulled the vertex's direction from the region's bearings [sigma]


def _prior(region: Region, ring: Ring, half: float | None = None):
    """Mean and variance of the direction a region's normal or vertex can have: inside every cone
    of the region (within ``half`` of its first and last bearing, give or take half the bearing
    spacing): uniform over that interval, as a Gaussian of equal mean and variance. Its neighbours'
    cones say nothing for sure (a closer echo may have hidden it there). ``half``: the cone's half
    angle seen from the turning centre: h for a plane's normal, less for a vertex (the sensor sits
    off the centre)."""
    h = ring.half_angle if half is None else half
    lo = region.b_max - h - 0.5 * region.spacing
    hi = region.b_min + h + 0.5 * region.spacing
    if hi < lo:            # wider than one beam (a rough wall): the whole region bounds it
        lo, hi = region.b_min, region.b_max
    mean = 0.5 * (lo + hi)
    width = max(hi - lo, region.spacing)    # the edges are known to a bearing step at best
    return mean, width ** 2 / 12.0


def _pose_jacobian_origin(scan: ScanData, idx: np.ndarray) -> np.ndarray:
    """d S_i / d (common pose error dx, dy, dphi) of base_link, (n, 2, 3): a rigid shift and a
    rotation of the whole scan about the robot centre."""
    n = len(idx)
    J = np.zeros((n, 2, 3))
    J[:, 0, 0] = 1.0
    J[:, 1, 1] = 1.0
    rel = scan.origin[idx] - scan.pose[idx, :2]
    J[:, 0, 2] = -rel[:, 1]
    J[:, 1, 2] = rel[:, 0]
    return J


def _common_pose_cov(scan: ScanData, idx: np.ndarray) -> np.ndarray:
    """The pose covariance of a region's readings, taken as one shared error (the readings of one
    scan share the odometry's drift): their mean covariance."""
    if not len(idx):
        return np.zeros((3, 3))
    return np.mean(scan.pose_cov[idx], axis=0)


def _robust(fit, scan, region, ring, s, **kw):
    """Fit, drop readings more than ``consistency_sigma`` sigma off the fit, fit again (twice)."""
    idx = region.readings
    out = None
    for _ in range(3):
        out = fit(scan, region, ring, s, idx, **kw)
        if out is None:
            return None
        res = np.abs(out.residuals) / scan.sigma[idx]
        keep = res <= s.consistency_sigma
        if keep.all() or keep.sum() < s.min_fit_readings:
            break
        idx = idx[keep]
    return out


def fit_plane(scan: ScanData, region: Region, ring: Ring, s: InterpretSettings) -> Line | None:
    """The plane hypothesis of a region, robustly (outliers dropped)."""
    return _robust(_fit_plane, scan, region, ring, s)


def trim_to_cone(scan: ScanData, region: Region, line: Line, ring: Ring, s: InterpretSettings) -> Line:
    """A wall refitted to the readings that can be its plane echoes.

    A plane echoes only while its normal lies inside the cone, so a reading whose axis is more
    than h + ``cone_margin`` (+ 2 sigma of the fitted alpha) off the fitted normal came from
    something else at nearly the same range: a corner at the wall's end, a rough face's diffuse
    echoes from the cone's edge, a jamb's edge. Twice, each time choosing among the readings the
    wall was first fitted to, about the normal fitted last. The wall stays as it was when fewer
    than ``min_fit_readings`` would be left, or when the refit's normal lies farther from the
    region's bearings than before (``prior_z``): the normal it was trimmed about was itself off,
    and a trim about a wrong normal drops good echoes on one side and pulls it farther off."""
    out, pool = line, line.used
    for _ in range(2):
        reach = ring.half_angle + s.cone_margin + 2.0 * math.sqrt(max(float(out.cov[1, 1]), 0.0))
        keep = np.abs(_wrap(scan.bearing[pool] - out.alpha)) <= reach
        if keep.sum() < s.min_fit_readings or np.array_equal(pool[keep], out.used):
            break
        sub = Region(groups=region.groups, readings=pool[keep], b_min=region.b_min, b_max=region.b_max,
                     spacing=region.spacing, outer=region.outer)
        nxt = _robust(_fit_plane, scan, sub, ring, s)
        if nxt is None or abs(nxt.prior_z) > abs(out.prior_z):
            break           # none, or pulled farther from the region's bearings: trimmed about a wrong normal
        out = nxt
    return out


def fit_corner(scan: ScanData, region: Region, ring: Ring, s: InterpretSettings, host=None) -> Corner | None:
    """The corner hypothesis of a region, robustly (outliers dropped). ``host``: the walls the
    vertex belongs to, [(Line, lo, hi)]: the vertex lies between lo and hi behind each (a door's
    recess: recess_min..recess_max; where two walls meet: -+recess_front; on a certain wall's line
    beyond edge_reach, either: -recess_front..recess_max), uniform, used as a Gaussian together
    with the line's own covariance."""
    return _robust(_fit_corner, scan, region, ring, s, host=host)


def _fit_plane(scan: ScanData, region: Region, ring: Ring, s: InterpretSettings, idx) -> Line | None:
    """Weighted Gauss-Newton fit of ``r_i = rho - n(alpha) . S_i`` with the region's prior on alpha."""
    if len(idx) < s.min_fit_readings:
        return None
    S, r, w = scan.origin[idx], scan.range[idx], 1.0 / scan.sigma[idx] ** 2
    a0, var_a = _prior(region, ring)
    a = a0
    rho = float(np.median(r + S[:, 0] * math.cos(a) + S[:, 1] * math.sin(a)))
    for _ in range(int(s.max_iterations)):
        c, sn = math.cos(a), math.sin(a)
        pred = rho - (S[:, 0] * c + S[:, 1] * sn)
        res = r - pred
        J = np.column_stack([np.ones(len(idx)), S[:, 0] * sn - S[:, 1] * c])
        H = J.T @ (J * w[:, None]) + np.diag([0.0, 1.0 / var_a])
        g = J.T @ (w * res) + np.array([0.0, (a0 - a) / var_a])
        step = np.linalg.solve(H, g)
        rho += float(step[0])
        a += float(step[1])
        if abs(step[0]) < 1e-7 and abs(step[1]) < 1e-8:
            break
    c, sn = math.cos(a), math.sin(a)
    J = np.column_stack([np.ones(len(idx)), S[:, 0] * sn - S[:, 1] * c])
    H = J.T @ (J * w[:, None]) + np.diag([0.0, 1.0 / var_a])
    cov = np.linalg.inv(H)
    # a common pose error moves every S_i: d(params) = -H^-1 J^T W (d pred / d pose) d pose
    Jo = _pose_jacobian_origin(scan, idx)                       # (n, 2, 3)
    dpred = -(c * Jo[:, 0, :] + sn * Jo[:, 1, :])               # (n, 3): d pred_i / d pose
    # ... and rotates the bearings, hence the prior's centre, with dphi
    G = -cov @ (J.T @ (dpred * w[:, None]))                     # (2, 3)
    G[1, 2] += float(cov[1, 1] / var_a)
    P = _common_pose_cov(scan, idx)
    cov = cov + G @ P @ G.T
    res = r - (rho - (S[:, 0] * c + S[:, 1] * sn))
    rho_sign = 1
    if rho < 0:                                                  # keep rho >= 0
        rho, a, rho_sign = -rho, a + math.pi, -1
    feet = S + r[:, None] * np.array([math.cos(a), math.sin(a)]) * (1 if rho >= 0 else -1)
    t = np.array([-math.sin(a), math.cos(a)])
    u = feet @ t
    base = rho * np.array([math.cos(a), math.sin(a)])
    start, end = base + float(u.min()) * t, base + float(u.max()) * t
    z = float(_wrap(a - a0)) / math.sqrt(var_a) if rho_sign > 0 else float(_wrap(a - math.pi - a0)) / math.sqrt(var_a)
    return Line(rho=float(rho), alpha=float(_wrap(a)), cov=0.5 * (cov + cov.T), start=start, end=end,
                readings=scan.index[idx], rms=float(np.sqrt(np.mean(res ** 2))), residuals=res, used=idx,
                prior_z=z, chi2r=float(np.sum((res / scan.sigma[idx]) ** 2) / max(1, len(idx) - 2)))


def _fit_corner(scan: ScanData, region: Region, ring: Ring, s: InterpretSettings, idx, host=None) -> Corner | None:
    """Weighted Gauss-Newton fit of ``r_i = |V - S_i|`` with the region's prior on V's direction
    from the robot."""
    if len(idx) < s.min_fit_readings:
        return None
    S, r, w = scan.origin[idx], scan.range[idx], 1.0 / scan.sigma[idx] ** 2
    C = np.mean(scan.pose[idx, :2], axis=0)
    d0 = float(np.median(r)) + ring.mount_radius
    # a vertex at D from the centre is inside a sensor's cone while it is within
    # h - asin(m sin h / D) of the sensor's bearing (the sensor sits m off the centre)
    half = ring.half_angle - math.asin(min(1.0, ring.mount_radius * math.sin(ring.half_angle) / d0))
    b0, var_b = _prior(region, ring, half)
    V = C + d0 * np.array([math.cos(b0), math.sin(b0)])

    def prior_terms(V):
        q = V - C
        d2 = float(q @ q)
        beta = math.atan2(q[1], q[0])
        jb = np.array([-q[1], q[0]]) / d2       # d beta / d V
        return float(_wrap(b0 - beta)), jb

    hosts = list(host or [])

    def host_terms(V):
        """Normal-equation terms of the host-wall priors: the vertex's offset behind each host
        line uniform in [lo, hi], as a Gaussian, plus the line's own uncertainty."""
        Hh, gh = np.zeros((2, 2)), np.zeros(2)
        for line, lo, hi in hosts:
            n = np.array([math.cos(line.alpha), math.sin(line.alpha)])
            t = np.array([-n[1], n[0]])
            j = np.array([-1.0, float(t @ V)])            # d(n.V - rho) / d(rho, alpha)
            var = (hi - lo) ** 2 / 12.0 + float(j @ line.cov @ j)
            e = 0.5 * (lo + hi) - (float(n @ V) - line.rho)
            Hh += np.outer(n, n) / var
            gh += n * e / var
        return Hh, gh

    def normal_eq(V):
        D = V[None] - S
        dist = np.hypot(D[:, 0], D[:, 1])
        J = D / dist[:, None]
        res = r - dist
        eb, jb = prior_terms(V)
        Hh, gh = host_terms(V)
        H = J.T @ (J * w[:, None]) + np.outer(jb, jb) / var_b + Hh
        g = J.T @ (w * res) + jb * eb / var_b + gh
        return H, g, J, jb

    for _ in range(int(s.max_iterations)):
        H, g, J, jb = normal_eq(V)
        step = np.linalg.solve(H, g)
        V = V + step
        if float(np.hypot(*step)) < 1e-7:
            break
    H, g, J, jb = normal_eq(V)
    cov = np.linalg.inv(H)
    Jo = _pose_jacobian_origin(scan, idx)
    dpred = -np.einsum("nk,nkj->nj", J, Jo)                       # d |V - S_i| / d pose
    G = -cov @ (J.T @ (dpred * w[:, None]))                       # (2, 3)
    # the prior's direction turns with dphi: d beta0 = dphi moves V tangentially
    G[:, 2] += cov @ jb / var_b
    P = _common_pose_cov(scan, idx)
    cov = s.corner_cov_inflation * cov + G @ P @ G.T
    res = r - np.hypot(*(V[None] - S).T)
    eb, _ = prior_terms(V)
    return Corner(point=V, cov=0.5 * (cov + cov.T), readings=scan.index[idx], residuals=res, used=idx,
                  prior_z=-eb / math.sqrt(var_b))


def chord_patch(origin, bearing: float, r: float, sigma_r: float, half_angle: float):
    """The Gaussian of an unexplained reading: mean on the axis at range r, sigma_r along the axis,
    ``r sin(h) / sqrt(3)`` along the chord (SCIENCE.md §5). Returns (mean (2,), cov (2, 2))."""
    u = np.array([math.cos(bearing), math.sin(bearing)])
    t = np.array([-u[1], u[0]])
    mean = np.asarray(origin, float) + r * u
    sc = r * math.sin(half_angle) / math.sqrt(3.0)
    cov = sigma_r ** 2 * np.outer(u, u) + sc ** 2 * np.outer(t, t)
    return mean, cov


# ----------------------------------------------------------------------------------------------
# the whole scan

@dataclass
class Features:
    """What one scan says (all in the scan frame). ``specular``/``multipath``/``patch_readings``
    index the scan's readings as received."""

    lines: list
    corners: list
    free_space: np.ndarray          # (K, 2) polygon, counter-clockwise
    specular: list
    multipath: list
    patches: list                   # (mean (2,), cov (2, 2))
    patch_readings: list
    regions: list
    rejected: dict

    @property
    def n_rejected(self) -> int:
        return int(sum(self.rejected.values()))


def _line_point_offset(line_rho: float, line_alpha: float, p) -> float:
    """Signed distance of p beyond the line (positive: on the far side from the origin side where
    n . x < rho)."""
    return float(p[0] * math.cos(line_alpha) + p[1] * math.sin(line_alpha) - line_rho)


def _angle_between_dirs(a: float, b: float) -> float:
    return abs(float(_wrap(a - b)))


def _hosts(line: Line, corner: Corner, reg: Region, h: float, s: InterpretSettings) -> bool:
    """Does the wall ``line`` host the vertex of ``corner`` as a door's recess corner: the vertex
    between recess_min and recess_max behind the line, seen more than a half beam off its normal."""
    off = _line_point_offset(line.rho, line.alpha, corner.point)
    return s.recess_min <= off <= s.recess_max and _angle_between_dirs(reg.mid, line.alpha) > h


def _meets(line: Line, corner: Corner, reg: Region, C, h: float, s: InterpretSettings) -> bool:
    """Is the vertex of the one-beam region ``reg`` a corner of the wall ``line``: on the line
    (within ``recess_front`` and 3 sigma of the vertex across it, that sigma at most
    ``meet_sigma``), seen more than a half beam off the line's normal, and farther from the robot
    than ``edge_reach``. There a convex edge (a jamb, the end of a wall at an opening) diffracts
    too weakly to fill a beam, and a plane whose foot lay on another wall's line would end there:
    the region is a concave corner, where another face meets the wall or a door's recess behind it
    (7 cm in the default hallway, which the scan cannot resolve across the line at this range)."""
    if s.edge_reach <= 0 or float(np.hypot(*(corner.point - C))) < s.edge_reach:
        return False
    if _angle_between_dirs(reg.mid, line.alpha) <= h:
        return False
    n = np.array([math.cos(line.alpha), math.sin(line.alpha)])
    var = float(n @ corner.cov @ n)
    if var > s.meet_sigma ** 2:
        return False
    off = _line_point_offset(line.rho, line.alpha, corner.point)
    return off * off <= 9.0 * (var + s.recess_front ** 2)


def curvature_test(scan: ScanData, region: Region, plane: Line, corner: Corner) -> float:
    """Delta chi^2 = chi^2(plane) - chi^2(corner) of a region's readings (data only, each term
    capped at 16): the ring's offset from the turning centre makes a plane's ranges and a
    corner's differ by up to m^2 sin^2(h) / 2D, a few mm within a metre. Strongly negative: a
    plane; strongly positive: a corner; near zero (far away): the ranges cannot tell."""
    idx = region.readings
    S, r, sg = scan.origin[idx], scan.range[idx], scan.sigma[idx]
    n = np.array([math.cos(plane.alpha), math.sin(plane.alpha)])
    ep = (r - (plane.rho - S @ n)) / sg
    ec = (r - np.hypot(*(corner.point[None] - S).T)) / sg
    keep = (np.abs(ep) < 4) | (np.abs(ec) < 4)
    return float(np.sum(np.minimum(ep[keep] ** 2, 16)) - np.sum(np.minimum(ec[keep] ** 2, 16)))


def rough_test(scan: ScanData, outer: Region, plane: Line, ring: Ring, s: InterpretSettings) -> float:
    """Delta chi^2 = chi^2(rough plane) - chi^2(point) over a wide region's readings: a rough face
    echoes from the cone's edge off its normal, r = d / cos(|b - alpha| - h) beyond h, while a small
    object stays at |V - S|. Positive: the point explains the ranges better."""
    pt = fit_corner(scan, outer, ring, s)
    if pt is None:
        return 0.0
    idx = outer.readings
    S, r, sg, b = scan.origin[idx], scan.range[idx], scan.sigma[idx], scan.bearing[idx]
    n = np.array([math.cos(plane.alpha), math.sin(plane.alpha)])
    off = np.maximum(np.abs(_wrap(b - plane.alpha)) - ring.half_angle, 0.0)
    pred = (plane.rho - S @ n) / np.cos(np.minimum(off, 1.4))
    ep = (r - pred) / sg
    ec = (r - np.hypot(*(pt.point[None] - S).T)) / sg
    return float(np.sum(np.minimum(ep ** 2, 16)) - np.sum(np.minimum(ec ** 2, 16)))


def chi2r_bound(dof: int, z: float = 3.09) -> float:
    """The reduced chi2 that a fit of ``dof`` degrees of freedom exceeds with probability 0.001
    (``z`` = 3.09 standard normal deviates; Wilson-Hilferty, within 0.5 % of the exact quantile
    from 14 dof up): 2.58 at 14, 1.95 at 32, 1.31 at 234. A region of 20 readings (a stop's scan
    in a mission) spreads far wider than one of 400 (the experiment's)."""
    k = max(int(dof), 1)
    return float((1.0 - 2.0 / (9.0 * k) + z * math.sqrt(2.0 / (9.0 * k))) ** 3)


def _intersection(l1: Line, l2: Line):
    """Where two lines meet, or None when they are within 30 deg of parallel."""
    A = np.array([[math.cos(l1.alpha), math.sin(l1.alpha)], [math.cos(l2.alpha), math.sin(l2.alpha)]])
    if abs(np.linalg.det(A)) < math.sin(math.radians(30)):
        return None
    return np.linalg.solve(A, np.array([l1.rho, l2.rho]))


def _classify(scan, regs, planes, corners, ring, s, map_lines):
    """Decide per region (step 4): "plane", "corner", "?" (one beam wide, either), "point" (narrower
    than a beam: a convex edge or a post, left to chord patches) or "specular" (decided later).
    Returns (kinds, hosts: region -> [(wall Line, lo, hi)] its corner belongs to)."""
    h = ring.half_angle
    kinds = []
    curved: set = set()
    no_plane: set = set()
    for reg, pl, co in zip(regs, planes, corners):
        if pl is None or co is None:
            kinds.append("point")
        elif abs(pl.prior_z) > s.prior_gate and abs(co.prior_z) > s.prior_gate:
            kinds.append("point")          # the ranges disagree with the bearings: a mixture of echoes
        elif abs(pl.prior_z) > s.prior_gate:
            kinds.append("?")              # not a plane (its normal would leave the bearings): a corner at most
            no_plane.add(len(kinds) - 1)
            curved.add(len(kinds) - 1)
        elif reg.outer is not None:
            # a wide region (a rough face, echoing off-normal too): a plane, unless its ranges
            # look like a point's (a small rough object: a column, a post)
            kinds.append("point" if rough_test(scan, reg.outer, pl, ring, s) > s.curvature_chi2 else "plane")
        elif reg.width < 2 * h - s.beam_width_slack:
            kinds.append("point")
        else:
            dchi = curvature_test(scan, reg, pl, co)
            # only a plane is certified by its ranges: a rough face or a convex edge curves like a
            # corner; a region that curves so is never made a plane by the rules below
            kinds.append("plane" if dchi < -s.curvature_chi2 else "?")
            if dchi > s.lean_chi2:         # leaning towards a point: never promoted to a plane
                curved.add(len(kinds) - 1)
    n = len(regs)
    known = list(map_lines)
    hosts: dict = {}
    C = np.mean(scan.pose[:, :2], axis=0) if len(scan) else np.zeros(2)

    def certain_walls(skip=-1):
        return [planes[k] for k in range(n) if kinds[k] == "plane" and k != skip] + known

    def ghost(q) -> bool:
        """Region q's vertex lies behind a certain wall on the robot's far side: an image seen
        through a mirror, never a host nor a corner."""
        for w in certain_walls(q):
            if _line_point_offset(w.rho, w.alpha, C) < 0 and \
                    _line_point_offset(w.rho, w.alpha, corners[q].point) > s.recess_max:
                return True
        return False

    # walls across the robot: a one-beam region antiparallel to a certain wall
    for i in range(n):
        if kinds[i] != "plane" or planes[i] is None:
            continue
        for j in range(n):
            if kinds[j] == "?" and _angle_between_dirs(planes[i].alpha + math.pi, planes[j].alpha) <= s.parallel_tol \
                    and not ghost(j) and j not in curved:
                kinds[j] = "plane"
    changed = True
    while changed:
        changed = False
        ghosts = {q for q in range(n) if kinds[q] in ("?", "corner") and ghost(q)}
        for q in ghosts:
            if kinds[q] == "corner":       # a corner behind a wall is an image: let the mirror test decide
                kinds[q] = "?"
        # corners of certain walls
        for q in range(n):
            if kinds[q] != "?" or q in ghosts:
                continue
            for w in certain_walls(q):
                if _hosts(w, corners[q], regs[q], h, s):
                    kinds[q] = "corner"
                    hosts[q] = [(w, s.recess_min, s.recess_max)]
                    changed = True
                    break
                if _meets(w, corners[q], regs[q], C, h, s):
                    # where another face meets the wall, or a door's recess behind it: at this range
                    # the scan cannot tell the two apart (recess_front in front to recess_max behind)
                    kinds[q] = "corner"
                    hosts[q] = [(w, -s.recess_front, s.recess_max)]
                    changed = True
                    break
        # mutual support: a one-beam region whose line would host another's vertex as a door's
        # recess (and whose own ranges do not lean to a point) is a wall, the other its corner
        if s.mutual_support:
            for i in range(n):
                if kinds[i] != "?" or i in ghosts or i in curved:
                    continue
                for j in range(n):
                    if j != i and kinds[j] == "?" and j not in ghosts and _hosts(planes[i], corners[j], regs[j], h, s):
                        kinds[i] = "plane"
                        kinds[j] = "corner"
                        hosts[j] = [(planes[i], s.recess_min, s.recess_max)]
                        changed = True
                        break
        # two one-beam walls meeting at a third region's vertex: a room or hall corner
        amb = [q for q in range(n) if kinds[q] == "?" and q not in ghosts and q not in curved]
        for i in amb:
            for j in amb:
                if j <= i or kinds[i] != "?" or kinds[j] != "?":
                    continue
                X = _intersection(planes[i], planes[j])
                if X is None:
                    continue
                for k in range(n):
                    if k in (i, j) or kinds[k] not in ("?", "corner") or k in ghosts:
                        continue
                    ck = corners[k]
                    d = ck.point - X
                    # the vertex where both walls meet, seen between their normals (a concave corner)
                    between = abs(_angle_between_dirs(regs[k].mid, planes[i].alpha) +
                                  _angle_between_dirs(regs[k].mid, planes[j].alpha) -
                                  _angle_between_dirs(planes[i].alpha, planes[j].alpha)) < 1e-6
                    if between and float(d @ np.linalg.solve(ck.cov + np.eye(2) * s.recess_front ** 2, d)) <= 9.0 and \
                            _angle_between_dirs(regs[k].mid, planes[i].alpha) > h and \
                            _angle_between_dirs(regs[k].mid, planes[j].alpha) > h:
                        kinds[i] = kinds[j] = "plane"
                        kinds[k] = "corner"
                        hosts[k] = [(planes[i], -s.recess_front, s.recess_front),
                                    (planes[j], -s.recess_front, s.recess_front)]
                        changed = True
                        break
    for q in range(n):
        if kinds[q] == "corner" and q not in hosts and ghost(q):
            kinds[q] = "?"
    for q in no_plane:                     # a one-beam region that cannot be a wall stays a corner candidate
        if kinds[q] == "?":
            kinds[q] = "?corner"
    for q in range(n):                     # a wall whose ranges fit no one plane: a mixture of faces
        pl = planes[q]
        if kinds[q] == "plane" and pl.used is not None and \
                pl.chi2r > max(s.misfit_chi2r, chi2r_bound(len(pl.used) - 2)):
            kinds[q] = "point"
    return kinds, hosts


def _as_line(m) -> Line:
    """A known wall (rho, alpha[, start, end[, cov (2, 2)[, mirror_reach]]]) as a Line. With a
    ``mirror_reach`` (a map's wall, split at its doors) it mirrors a reading only when every path of
    the reading's cone meets it within its extent plus that reach: no image-source test beyond."""
    rho, alpha = float(m[0]), float(m[1])
    st = np.asarray(m[2], float) if len(m) > 2 and m[2] is not None else None
    en = np.asarray(m[3], float) if len(m) > 3 and m[3] is not None else None
    cov = np.asarray(m[4], float) if len(m) > 4 else np.diag([0.01 ** 2, math.radians(0.5) ** 2])
    reach = float(m[5]) if len(m) > 5 and m[5] is not None else None
    return Line(rho=rho, alpha=alpha, cov=cov, start=st, end=en, readings=np.zeros(0, int), rms=0.0,
                mirror_reach=reach)


def _image_supported(P, rho, alpha, corner_pts, target_lines, gate_pt, gate_line) -> bool:
    """Image-source test: P mirrored through the line (rho, alpha) lands on a corner or a wall seen
    directly (the second surface of a double bounce)."""
    n = np.array([math.cos(alpha), math.sin(alpha)])
    P_img = P - 2.0 * (float(P @ n) - rho) * n
    if any(float(np.hypot(*(P_img - T))) <= gate_pt for T in corner_pts):
        return True
    return any(abs(float(P_img @ np.array([math.cos(a2), math.sin(a2)])) - r2) <= gate_line
               and abs(float(_wrap(a2 - alpha))) > 1e-6 for r2, a2 in target_lines)


def _axis_crossing(S, u, rho, alpha):
    """Distance t along the axis from S where it meets the line, or inf when it moves away."""
    n = np.array([math.cos(alpha), math.sin(alpha)])
    den = float(u @ n)
    if den <= 1e-9:
        return math.inf
    t = (rho - float(S @ n)) / den
    return t if t > 0 else math.inf


def interpret(scan: ScanData, ring: Ring, s: InterpretSettings | None = None,
              map_lines: Sequence = ()) -> Features:
    """Interpret one scan (module docstring). ``map_lines``: known walls ``(rho, alpha[, start,
    end[, cov]])`` in the scan frame, from the world model once a map exists: mirrors and hosts of
    corners."""
    s = s or InterpretSettings()
    known = [_as_line(m) for m in map_lines]
    groups = bearing_groups(scan, s)
    regs = regions(groups, scan, ring, s)
    wide = [r for r in regs if r.width > 2 * ring.half_angle + s.beam_width_slack]
    regs = [core_window(r, groups, ring) if r in wide else r for r in regs]
    planes = [fit_plane(scan, r, ring, s) for r in regs]
    corners = [fit_corner(scan, r, ring, s) for r in regs]
    kinds, hosts = _classify(scan, regs, planes, corners, ring, s, known)
    if s.cone_trim:
        for q in range(len(regs)):                # a wall: its plane echoes only
            if kinds[q] == "plane":
                planes[q] = trim_to_cone(scan, regs[q], planes[q], ring, s)
    for q, host in hosts.items():                 # a corner of a wall: refit with the wall's prior
        c = fit_corner(scan, regs[q], ring, s, host=host)
        if c is not None:
            corners[q] = c
    walls = [planes[q] for q in range(len(regs)) if kinds[q] == "plane"] + known
    corner_pts = [corners[q].point for q in range(len(regs)) if kinds[q] == "corner"]
    target_lines = [(w.rho, w.alpha) for w in walls]
    h = ring.half_angle

    def mirror_of(P, S, u, r, margin, cone=True):
        """The wall that explains point P (read at range r along u from S) as a double bounce:
        P lies behind it, and either its mirror image lands on something seen directly (the
        image-source test) or the axis meets the wall within ``mirror_reach`` of where it was seen
        (farther along, an unseen opening could let a direct echo through)."""
        b = math.atan2(u[1], u[0])
        for w in walls:
            t = _axis_crossing(S, u, w.rho, w.alpha)
            if not (t + margin < r):
                continue
            if not cone and _line_point_offset(w.rho, w.alpha, P) <= margin:
                continue        # a vertex up to a recess behind the wall (seen at grazing incidence: far along the axis)
            if cone:
                # could any point of the cone's arc at range r be a direct echo, in front of the
                # wall or in a recess of it? (the arc's nearest point to the robot's side)
                worst = min(abs(float(_wrap(b - w.alpha))) + h, math.pi)
                if _line_point_offset(w.rho, w.alpha, S) + r * math.cos(worst) <= s.recess_max:
                    continue
            near = True
            if w.start is not None and w.end is not None:
                tt = np.array([-math.sin(w.alpha), math.cos(w.alpha)])
                lo, hi = sorted((float(w.start @ tt), float(w.end @ tt)))
                reach = w.mirror_reach if w.mirror_reach is not None else \
                    s.map_mirror_reach if any(w is k for k in known) else s.mirror_reach
                # a map's wall (its whole extent known): only when every path of the cone meets it
                # there (an edge of the cone past its end or through a door could echo directly)
                rays = (0.0,) if w.mirror_reach is None else (-h, 0.0, h)
                for da in rays:
                    ue = u if da == 0.0 else np.array([math.cos(b + da), math.sin(b + da)])
                    te = t if da == 0.0 else _axis_crossing(S, ue, w.rho, w.alpha)
                    if not (te < r and lo - reach <= float((S + te * ue) @ tt) <= hi + reach):
                        near = False
                        break
            if near or (w.mirror_reach is None and _image_supported(P, w.rho, w.alpha, corner_pts, target_lines,
                                                                    s.multipath_gate + r * math.sin(h),
                                                                    s.multipath_gate)):
                return w
        return None

    # one-beam regions behind a wall whose mirror image lands on something seen: specular
    C = np.mean(scan.pose[:, :2], axis=0) if len(scan) else np.zeros(2)
    for q, reg in enumerate(regs):
        if kinds[q] not in ("?", "?corner"):
            continue
        V = corners[q].point
        d = float(np.hypot(*(V - C)))
        u = (V - C) / max(d, 1e-9)
        if mirror_of(V, C, u, d, s.recess_max, cone=False) is not None:
            kinds[q] = "specular"
    lines_out, corners_out = [], []
    explained = np.zeros(len(scan), bool)
    forced = np.zeros(len(scan), bool)
    for q, (reg, kind) in enumerate(zip(regs, kinds)):
        if kind == "point":
            continue
        if kind == "specular":
            forced[reg.readings] = True
            continue
        if kind in ("plane", "?"):
            ln = planes[q]
            ln.may_be_corner = kind == "?"
            ln.region = q
            lines_out.append(ln)
        if kind in ("corner", "?", "?corner"):
            c = corners[q]
            c.ambiguous = kind != "corner"
            c.region = q
            corners_out.append(c)
        explained[reg.readings] = True
    specular, multipath = [], []
    for p in range(len(scan)):
        if explained[p] or not math.isfinite(scan.range[p]):
            continue
        S = scan.origin[p]
        u = np.array([math.cos(scan.bearing[p]), math.sin(scan.bearing[p])])
        r = float(scan.range[p])
        margin = s.mirror_margin_sigma * scan.sigma[p] + 0.02
        w = mirror_of(S + r * u, S, u, r, margin)
        if w is not None or forced[p]:
            specular.append(int(scan.index[p]))
            multipath.append(int(scan.index[p]))     # every explained one is a double bounce
            explained[p] = True
    patches, patch_readings = [], []
    for p in range(len(scan)):
        if explained[p] or not math.isfinite(scan.range[p]):
            continue
        patches.append(chord_patch(scan.origin[p], float(scan.bearing[p]), float(scan.range[p]),
                                   float(scan.sigma[p]), h))
        patch_readings.append(int(scan.index[p]))
    free = _free_space(scan, groups, regs, kinds, lines_out, corners_out, ring)
    return Features(lines=lines_out, corners=corners_out, free_space=free, specular=specular,
                    multipath=multipath, patches=patches, patch_readings=patch_readings, regions=regs,
                    rejected=dict(scan.rejected))


def _free_space(scan, groups, regs, kinds, lines, corners, ring, free_reach: float = 3.0) -> np.ndarray:
    """Star polygon of the space the explained echoes swept clear (step 6), around the turning
    centre. Only what an echo's own path certifies: for a wall, the feet of its readings on it (the
    region between the robot and the segment it saw); for a corner, or a one-beam region that may
    be one, its vertex (an undecided one only within ``free_reach``: farther it may be a multipath
    image behind a wall); everywhere else the robot's body. Each vertex is pulled in by 3 sigma +
    3 cm: a corner by its own, a wall's foot by the larger of the line's sigma across itself at
    the foot (from rho and alpha) and its reading's range noise. A reading's axis point
    certifies nothing (a rough face echoes from the cone's edge, past walls nearer along the
    axis)."""
    if not len(scan):
        return np.zeros((0, 2))
    C = np.mean(scan.pose[:, :2], axis=0)
    body = ring.mount_radius
    pos = {int(ix): p for p, ix in enumerate(scan.index)}
    verts, spans = [], []

    def add(P, shrink):
        d = float(np.hypot(*(P - C)))
        b = math.atan2(P[1] - C[1], P[0] - C[0])
        verts.append((b, max(body, d - shrink)))
        return b

    for ln in lines:
        if ln.may_be_corner:              # either hypothesis puts an echo at the vertex: only that
            continue
        n = np.array([math.cos(ln.alpha), math.sin(ln.alpha)])
        ps = [pos[int(i)] for i in ln.readings if int(i) in pos]
        if not ps:
            continue
        feet = scan.origin[ps] + (ln.rho - scan.origin[ps] @ n)[:, None] * n
        t = feet @ np.array([-n[1], n[0]])
        order = np.argsort(t)
        pick = order[np.linspace(0, len(order) - 1, min(len(order), 7)).astype(int)]
        # each foot pulled in by where the line is known to lie there (rho and alpha: at u along
        # the line, d(n.P - rho) / d(rho, alpha) = (-1, u)), and at least by its own reading's
        # range noise: a far wall and a panel recessed behind it lie within one reading's noise
        # and can make one line, whose rho is known far better than where either face is
        sg = scan.sigma[ps]
        c = np.asarray(ln.cov, float)
        u = t[pick]
        across = np.sqrt(np.maximum(c[0, 0] - 2.0 * u * c[0, 1] + u * u * c[1, 1], 0.0))
        bs = [add(feet[k], 3.0 * max(float(a), float(sg[k])) + 0.03) for k, a in zip(pick, across)]
        rel = [float(_wrap(b - bs[0])) for b in bs]          # around the first foot (no +-pi jump)
        spans.append((bs[0] + 0.5 * (min(rel) + max(rel)), 0.5 * (max(rel) - min(rel))))
    for c in corners:
        if c.ambiguous and float(np.hypot(*(c.point - C))) > free_reach:
            continue                      # far and undecided: may be a multipath image behind a wall
        sig = math.sqrt(max(float(np.max(np.linalg.eigvalsh(c.cov))), 0.0))
        b = add(c.point, 3.0 * sig + 0.03)
        spans.append((b, 0.0))
    for g in groups:                      # the body elsewhere (outside every feature's span)
        if not any(abs(float(_wrap(g.bearing - mid))) <= half + 1e-9 for mid, half in spans):
            verts.append((g.bearing, body))
    verts = [(float(_wrap(b)), r) for b, r in verts]
    verts.sort()
    return np.array([C + r * np.array([math.cos(b), math.sin(b)]) for b, r in verts])


# ----------------------------------------------------------------------------------------------
# frames and the second viewpoint

def line_to_frame(rho: float, alpha: float, cov, T, T_cov=None):
    """A line (rho, alpha) in frame B, given T = pose of B in A (x, y, phi): the same line in A,
    with its covariance (the line's own plus T's, through the Jacobians)."""
    x, y, phi = (float(v) for v in T)
    a2 = alpha + phi
    rho2 = rho + x * math.cos(a2) + y * math.sin(a2)
    Jl = np.array([[1.0, -x * math.sin(a2) + y * math.cos(a2)], [0.0, 1.0]])
    JT = np.array([[math.cos(a2), math.sin(a2), -x * math.sin(a2) + y * math.cos(a2)], [0.0, 0.0, 1.0]])
    c = Jl @ np.asarray(cov, float) @ Jl.T
    if T_cov is not None:
        c = c + JT @ np.asarray(T_cov, float) @ JT.T
    if rho2 < 0:
        rho2, a2 = -rho2, a2 + math.pi
    return float(rho2), float(_wrap(a2)), c


def point_to_frame(p, cov, T, T_cov=None):
    """A point in frame B to frame A (T = pose of B in A), with covariance."""
    x, y, phi = (float(v) for v in T)
    c, s_ = math.cos(phi), math.sin(phi)
    R = np.array([[c, -s_], [s_, c]])
    p = np.asarray(p, float)
    q = np.array([x, y]) + R @ p
    C = R @ np.asarray(cov, float) @ R.T
    if T_cov is not None:
        JT = np.array([[1.0, 0.0, -s_ * p[0] - c * p[1]], [0.0, 1.0, c * p[0] - s_ * p[1]]])
        C = C + JT @ np.asarray(T_cov, float) @ JT.T
    return q, C


_CHI2_2_95 = 5.991464547107979


def resolve_two_views(line_a: Line, corner_a: Corner, line_b: Line, corner_b: Corner, T_ab, T_ab_cov=None,
                      gate: float = _CHI2_2_95):
    """Decide a one-beam region seen from two viewpoints: A's hypotheses (line_a, corner_a) in
    frame A, B's (line_b, corner_b) in frame B, T_ab the pose of B in A. A plane's tangent lines
    coincide from both places; a corner's vertices coincide. Returns ("plane" | "corner" |
    "ambiguous", d2_plane, d2_corner), the squared Mahalanobis distances of each hypothesis'
    disagreement (2 dof)."""
    rho_b, al_b, cl_b = line_to_frame(line_b.rho, line_b.alpha, line_b.cov, T_ab, T_ab_cov)
    dl = np.array([rho_b - line_a.rho, float(_wrap(al_b - line_a.alpha))])
    if abs(dl[1]) > math.pi / 2:          # the same line seen with the opposite normal
        dl = np.array([-rho_b - line_a.rho, float(_wrap(al_b + math.pi - line_a.alpha))])
    d2_plane = float(dl @ np.linalg.solve(line_a.cov + cl_b, dl))
    pb, cb = point_to_frame(corner_b.point, corner_b.cov, T_ab, T_ab_cov)
    dc = pb - corner_a.point
    d2_corner = float(dc @ np.linalg.solve(corner_a.cov + cb, dc))
    ok_p, ok_c = d2_plane <= gate, d2_corner <= gate
    if ok_p and not ok_c:
        return "plane", d2_plane, d2_corner
    if ok_c and not ok_p:
        return "corner", d2_plane, d2_corner
    return "ambiguous", d2_plane, d2_corner


def _merge2(x1, c1, x2, c2):
    """Kalman fusion of two independent 2-D estimates."""
    k = np.linalg.solve((c1 + c2).T, c1.T).T
    x = x1 + k @ (x2 - x1)
    c = c1 - k @ c1
    return x, 0.5 * (c + c.T)


def _on_walls(V, walls, s: InterpretSettings) -> bool:
    """Is V where a dihedral can be: between recess_min and recess_max behind a wall, or where two
    walls (more than 30 deg apart) meet, within recess_front?"""
    for rho, alpha in walls:
        if s.recess_min <= _line_point_offset(rho, alpha, V) <= s.recess_max:
            return True
    for i in range(len(walls)):
        for j in range(i + 1, len(walls)):
            (r1, a1), (r2, a2) = walls[i], walls[j]
            A = np.array([[math.cos(a1), math.sin(a1)], [math.cos(a2), math.sin(a2)]])
            if abs(np.linalg.det(A)) < math.sin(math.radians(30)):
                continue
            X = np.linalg.solve(A, np.array([r1, r2]))
            if float(np.hypot(*(X - V))) <= s.recess_front + 0.05:
                return True
    return False


def combine_views(prev: Features, cur: Features, T_prev_cur, T_cov=None, gate: float = _CHI2_2_95,
                  settings: InterpretSettings | None = None) -> dict:
    """The second viewpoint (paper §4.3 f; SCIENCE.md §5): features of the scan before (``prev``,
    in its frame A) decide the one-beam segments of this scan (``cur``, frame B), given the motion
    ``T_prev_cur`` = pose of B in A with covariance ``T_cov``. ``cur`` is changed in place:

    * an ambiguous region of B matched to one of A (ambiguous too, or certain) is resolved by
      :func:`resolve_two_views`: a corner keeps its vertex, now certain and fused with A's (Kalman,
      A's carried into B with the motion's covariance), and drops its line twin — if the vertex is
      where a dihedral can be (behind a wall either view is sure of by a recess, or where two
      meet; else it is a post or a convex edge and stays ambiguous); a wall keeps its line,
      certain, and drops its corner twin;
    * a certain corner of B that A saw too (gated) is fused with A's estimate (triangulated: the
      two beams' uncertainty across the view lines differs).

    Returns counts {"corners_resolved", "walls_resolved", "corners_fused"}."""
    T = np.asarray(T_prev_cur, float)
    Tc = np.zeros((3, 3)) if T_cov is None else np.asarray(T_cov, float)
    from mobi_common import se2

    T_ba, T_ba_cov = se2.inverse_cov(T, Tc)            # pose of A in B
    lines_a = {ln.region: ln for ln in prev.lines}
    corners_a = {c.region: c for c in prev.corners}
    regions_a = sorted(set(lines_a) | set(corners_a))
    counts = {"corners_resolved": 0, "walls_resolved": 0, "corners_fused": 0}
    lines_b = {ln.region: ln for ln in cur.lines}
    drop_lines, drop_corners = set(), set()
    s_ = settings or InterpretSettings()
    # the walls either view is sure of, in B
    walls = [(ln.rho, ln.alpha) for ln in cur.lines if not ln.may_be_corner]
    walls += [line_to_frame(ln.rho, ln.alpha, ln.cov, T_ba)[:2] for ln in prev.lines if not ln.may_be_corner]
    for c in cur.corners:
        twin = lines_b.get(c.region)
        best = None
        for q in regions_a:
            la, ca = lines_a.get(q), corners_a.get(q)
            if ca is None:
                continue
            pa, cpa = point_to_frame(ca.point, ca.cov, T_ba, T_ba_cov)
            d = pa - c.point
            d2c = float(d @ np.linalg.solve(cpa + c.cov, d))
            if c.ambiguous and twin is not None and la is not None and la.may_be_corner:
                kind, d2p, d2c2 = resolve_two_views(la, ca, twin, c, T, Tc, gate)
                if kind != "ambiguous" and (best is None or min(d2p, d2c2) < best[0]):
                    best = (min(d2p, d2c2), kind, pa, cpa)
            elif d2c <= gate and not ca.ambiguous and (best is None or d2c < best[0]):
                best = (d2c, "corner", pa, cpa)
        if best is None:
            continue
        _, kind, pa, cpa = best
        if kind == "corner" and c.ambiguous and not _on_walls(c.point, walls, s_):
            # a point from both places, but not where walls meet or recede: a post or a convex
            # edge, not a dihedral; it stays what it was
            continue
        if kind == "corner":
            c.point, c.cov = _merge2(c.point, c.cov, pa, cpa)
            if c.ambiguous:
                counts["corners_resolved"] += 1
                if twin is not None:
                    drop_lines.add(id(twin))
            else:
                counts["corners_fused"] += 1
            c.ambiguous = False
        elif kind == "plane" and twin is not None:
            twin.may_be_corner = False
            drop_corners.add(id(c))
            counts["walls_resolved"] += 1
    cur.lines = [ln for ln in cur.lines if id(ln) not in drop_lines]
    cur.corners = [c for c in cur.corners if id(c) not in drop_corners]
    return counts


def lines_to_frame(walls, T, T_cov=None) -> list:
    """Known walls ``(rho, alpha, start, end, cov[, mirror_reach])`` of frame A as known walls of frame B, for
    ``interpret``'s ``map_lines``, given T = pose of A in B (and its covariance): each line's
    covariance is its own carried over plus T's."""
    out = []
    for rho, alpha, start, end, cov, *rest in walls:      # (rest: a mirror reach, carried as it is)
        rho, alpha, cov = line_to_frame(rho, alpha, cov, T, T_cov)
        st, _ = point_to_frame(start, np.zeros((2, 2)), T)
        en, _ = point_to_frame(end, np.zeros((2, 2)), T)
        out.append((rho, alpha, st, en, cov, *rest))
    return out


def map_walls_in_scan(walls, T_map_odom, stop_cov, odom_then, origin) -> list:
    """A map's walls ``(rho, alpha, start, end, cov[, mirror_reach])`` in map as known walls of a scan.

    ``T_map_odom`` (3,): the pose of odom in map; ``stop_cov`` (3, 3): the covariance of the
    robot's pose in map at the map's newest stop; ``odom_then``: the odometry pose and covariance
    when map -> odom was published (None: unknown, all of the odometry's covariance counts);
    ``origin``: the odometry pose and covariance at a rotational scan's start, whose frame the scan
    is in (None: a passive scan, in odom). The scan's frame in map is map -> odom composed with the
    odometry then, and the odometry motion since (its covariance: the growth of the odometry's)."""
    from mobi_common import se2

    T_mo = np.asarray(T_map_odom, float)
    C_stop = np.asarray(stop_cov, float)
    if origin is None:
        T_map_scan, C = T_mo, C_stop
    else:
        pose0, cov0 = (np.asarray(v, float) for v in origin)
        O_m, C_m = odom_then if odom_then is not None else (pose0, np.zeros((3, 3)))
        rel = se2.compose(se2.inverse(O_m), pose0)
        T_map_scan, C = se2.compose_cov(se2.compose(T_mo, O_m), C_stop, rel, se2.relative_cov(O_m, C_m, cov0))
    T_scan_map, C_sm = se2.inverse_cov(T_map_scan, C)
    return lines_to_frame(walls, T_scan_map, C_sm)


def walls_in_frame(feats: Features, T, T_cov=None) -> list:
    """The certain walls of ``feats`` (frame A) as known walls of frame B (:func:`lines_to_frame`)."""
    return lines_to_frame([(ln.rho, ln.alpha, ln.start, ln.end, ln.cov) for ln in feats.lines if not ln.may_be_corner],
                          T, T_cov)
