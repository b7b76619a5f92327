"""Vertical edges in one (level) grey image, with their characteristics and sub-pixel sigma.

Pure module (numpy + OpenCV). Pipeline, for an image I (H, W) in grey levels, first averaged over
``row_bin`` rows (a vertical edge keeps its column; the noise per binned pixel drops by
sqrt(row_bin); row parameters are given in image rows and converted):

1. horizontal gradient: g = Sobel_x(I) / 8 (grey/px), smoothed over ``smooth_rows`` rows (the
   Sobel's own [1 2 1] row weights spread a run by one binned row at each end);
2. non-maximum suppression along each row, per polarity (a = max(+-g, 0)): a(c) >= a(c-1),
   a(c) > a(c+1), a >= threshold = max(``min_contrast`` / 4, ``noise_k`` * sigma_g) (a step of
   contrast C peaks at C/2);
3. vertical support: per polarity, the maxima are widened by one column (sub-pixel jitter) and
   closed over gaps of ``max_gap`` rows; runs of at least ``min_run`` consecutive rows in a column
   are candidate edges;
4. sub-pixel column: over the N rows of the run (less ``trim_frac`` of it at each end, where the
   floor and ceiling lines meet it), the mean central difference
   m(c) = mean_r (I(r, c+1) - I(r, c-1)) / 2 is fitted by a parabola through its peak
   (a, b, c) = (m(p-1), m(p), m(p+1)):  x = p + (a - c) / (2 (a - 2b + c))
   (exact for an area-sampled step edge). Rejected: b < 0.45 ``min_contrast``, a peak not
   significant (b < ``min_snr`` s_n / sqrt(2N)), a smooth ramp ((b - (a + c)/2) / b <
   ``min_sharpness``). A shorter run within ``dedup_px`` of a longer one (the same edge against
   another background, perhaps of the other polarity) widens its extent; an edge within
   ``shoulder_px`` of one of the other polarity ``shoulder_ratio`` times stronger is a shoulder of it
   (a shading halo, a round post's dark limb) and is dropped;
5. sigma of the column [px]: the fit's noise propagated from the pixel noise s_n (estimated from
   the image unless set): var(m) = s_n^2 / (2N), cov(m(p-1), m(p+1)) = -s_n^2 / (4N),
   grad x = ((c - b), (a - c), (b - a)) / (a - 2b + c)^2; plus a shape term (``shape_weight`` *
   (x_c - x))^2 with x_c the centroid of the five (signed) profile taps around the peak (equal to x
   for a clean step; a shading ramp, a dark limb, blur or a neighbouring edge make them disagree);
   plus ``sigma_floor``^2 (systematic sub-pixel error: sampling, resampling, lens; default
   0.072 px = 1/(4 sqrt 12), measured on isolated step edges of the simulator's 4x supersampled
   renderer); plus ``crowded_sigma``^2 for a crowded edge. ``fixed_sigma`` >= 0 replaces it all by
   one parameter.

Characteristics per edge: contrast (grey right - grey left, from the image means over the run at
2..4 px either side), grey levels either side, polarity (+1 dark-to-bright left to right), vertical
extent (first and last image row of the run), the peak strength b and whether another edge lies
within ``min_separation`` px over overlapping rows (``crowded``: its fit is biased).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np


@dataclass(frozen=True)
class EdgeSettings:
    min_contrast: float = field(default=4.0, metadata={"description": "least grey step of an edge"})
    noise_k: float = field(default=3.0, metadata={"description": "threshold on the smoothed gradient in its noise sigmas"})
    smooth_rows: int = field(default=5, metadata={"description": "rows of vertical box smoothing of the gradient (odd)"})
    min_run: int = field(default=20, metadata={"description": "least vertical support of an edge [rows]"})
    max_gap: int = field(default=2, metadata={"description": "gaps in the support bridged [rows]"})
    min_sharpness: float = field(default=0.3, metadata={"description": "least peak sharpness (b - (a + c)/2) / b of the profile (a step: 0.5)"})
    min_snr: float = field(default=5.0, metadata={"description": "least peak of the mean profile in its noise sigmas s_n / sqrt(2 N)"})
    shape_weight: float = field(default=1.0, metadata={"description": "weight of the shape term |5-tap centroid - parabola| in sigma (0: off)"})
    trim_frac: float = field(default=0.15, metadata={"description": "fraction of the run left out at each end for the fit and the greys"})
    dedup_px: float = field(default=1.5, metadata={"description": "runs closer than this [px] are one edge (the longest run's fit)"})
    shoulder_px: float = field(default=2.5, metadata={"description": "an edge this close [px] to a much stronger one of the other polarity is its shoulder (dropped)"})
    shoulder_ratio: float = field(default=2.0, metadata={"description": "strength ratio that makes the weaker edge a shoulder"})
    min_separation: float = field(default=3.0, metadata={"description": "an edge closer than this [px] to another is crowded"})
    crowded_sigma: float = field(default=0.5, metadata={"description": "sigma added in quadrature to a crowded edge [px]"})
    sigma_floor: float = field(default=0.072, metadata={"description": "systematic sub-pixel sigma added in quadrature [px]"})
    fixed_sigma: float = field(default=-1.0, metadata={"description": "if >= 0: this column sigma [px] for every edge instead of the per-edge estimate"})
    pixel_noise: float = field(default=-1.0, metadata={"description": "image noise sigma [grey]; < 0: estimate from the image"})
    row_bin: int = field(default=4, metadata={"description": "rows averaged into one before detection (vertical edges keep their columns; 1: off)"})
    border_px: int = field(default=5, metadata={"description": "columns ignored at the image sides and beside the invalid area (the greys either side need 4)"})

    def __post_init__(self):
        if self.min_contrast <= 0 or self.noise_k < 0:
            raise ValueError("min_contrast must be > 0 and noise_k >= 0")
        if self.smooth_rows < 1 or self.smooth_rows % 2 == 0:
            raise ValueError(f"smooth_rows must be odd and >= 1, got {self.smooth_rows}")
        if self.min_run < 3 or self.max_gap < 0 or self.border_px < 2 or self.row_bin < 1:
            raise ValueError("min_run >= 3, max_gap >= 0, border_px >= 2, row_bin >= 1 required")
        if self.dedup_px <= 0 or self.min_separation < 0 or self.sigma_floor < 0 or self.crowded_sigma < 0:
            raise ValueError("dedup_px > 0; min_separation, sigma_floor, crowded_sigma >= 0")


@dataclass
class Edges:
    """Edges of one image, arrays of length n. Columns/rows are image pixel coordinates."""

    column: np.ndarray       # sub-pixel column u [px]
    sigma: np.ndarray        # column sigma [px]
    row_top: np.ndarray      # first row of the run
    row_bottom: np.ndarray   # last row of the run
    polarity: np.ndarray     # +1 dark-to-bright (left to right), -1 bright-to-dark
    contrast: np.ndarray     # grey right - grey left
    grey_left: np.ndarray
    grey_right: np.ndarray
    strength: np.ndarray     # |peak of the mean central difference| [grey/px]
    crowded: np.ndarray      # bool
    noise: float = 0.0       # pixel noise sigma used

    def __len__(self) -> int:
        return len(self.column)

    @classmethod
    def empty(cls, noise: float = 0.0) -> "Edges":
        z = np.zeros(0)
        return cls(z, z, z, z, z.astype(np.int8), z, z, z, z, z.astype(bool), noise)


def estimate_noise(img: np.ndarray, valid: np.ndarray | None = None) -> float:
    """Pixel noise sigma [grey] from vertical differences (robust: 1.4826 MAD / sqrt 2), on every
    second row and third column (rows two apart: still one surface almost everywhere).

    In a 2.5-D scene seen by a level camera most vertical neighbours see the same surface, so the
    median absolute vertical difference measures the noise alone.
    """
    im = img[::2, ::3].astype(np.float32)           # a subsample is plenty for a median
    dv = np.abs(im[1:] - im[:-1])
    if valid is not None:
        v = valid[::2, ::3]
        dv = dv[v[1:] & v[:-1]]
    if dv.size == 0:
        return 0.0
    med = float(np.median(dv))
    if med == 0.0:  # quantised noiseless image: fall back to the mean
        return float(np.mean(dv)) / np.sqrt(2.0)
    return 1.4826 * med / np.sqrt(2.0)


def _runs(mask: np.ndarray, min_run: int):
    """Vertical runs of True in each column: (col, start_row, end_row_exclusive) arrays."""
    H, W = mask.shape
    m = np.zeros((W, H + 2), dtype=np.int8)
    m[:, 1:-1] = mask.T
    d = np.diff(m, axis=1)
    sc, sr = np.nonzero(d == 1)
    ec, er = np.nonzero(d == -1)
    keep = (er - sr) >= min_run
    return sc[keep], sr[keep], er[keep]


def detect_edges(img: np.ndarray, settings: EdgeSettings = EdgeSettings(),
                 valid: np.ndarray | None = None) -> Edges:
    """Vertical edges of a grey image ``img`` (H, W) (uint8 or float); ``valid`` (H, W) bool mask."""
    s = settings
    rb = int(s.row_bin)
    H0, W = img.shape
    if rb > 1:   # vertical binning: vertical edges keep their columns, the noise drops by sqrt(b)
        H = H0 // rb
        I = cv2.resize(img[: H * rb].astype(np.float32), (W, H), interpolation=cv2.INTER_AREA)
        if valid is not None:
            valid = cv2.resize(valid[: H * rb].astype(np.float32), (W, H), interpolation=cv2.INTER_AREA) > 0.999
    else:
        H = H0
        I = img if img.dtype in (np.uint8, np.float32) else img.astype(np.float32)
    min_run = max(3, -(-s.min_run // rb))
    max_gap = -(-s.max_gap // rb)
    smooth = max(1, int(round(s.smooth_rows / rb)) | 1)
    noise = s.pixel_noise if s.pixel_noise >= 0 else estimate_noise(I, valid)
    # Sobel 3x3 / 8 = (rows_w / 2) x [-1, 0, 1], rows_w = [1 2 1] / 4 (over binned rows)
    g = cv2.Sobel(I, cv2.CV_32F, 1, 0, ksize=3, scale=0.125)
    rows_w = np.array([1.0, 2.0, 1.0]) / 4.0
    if smooth > 1:
        g = cv2.blur(g, (1, smooth))
    # the smoothed gradient's noise: row weights rows_w averaged over `smooth` rows, x [-1, 0, 1] / 2
    rows_w = np.convolve(rows_w, np.ones(smooth) / smooth)
    sigma_g = noise * np.sqrt(np.sum(rows_w ** 2) / 2.0)
    thr = max(s.min_contrast / 4.0, s.noise_k * sigma_g)
    # usable pixels: not the image sides, not (near) the invalid area
    good = np.ones((H, W), np.uint8) if valid is None else valid.astype(np.uint8)
    if valid is not None:
        good = cv2.erode(good, np.ones((1, 2 * s.border_px + 1), np.uint8), borderValue=0)
    good[:, : s.border_px] = 0
    good[:, W - s.border_px:] = 0
    # non-maximum suppression along rows, per polarity: a(c) >= a(c-1), a(c) > a(c+1), a >= thr
    # with a = max(+-g, 0) (so a thin strip's two opposite edges both survive)
    good_b = good.astype(bool)
    peaks = {}
    for pol in (1, -1):
        a = np.maximum(g if pol > 0 else -g, 0.0)
        pk = np.zeros((H, W), dtype=bool)
        ac = a[:, 1:-1]
        pk[:, 1:-1] = (ac >= a[:, :-2]) & (ac > a[:, 2:]) & (ac >= thr)
        peaks[pol] = pk & good_b
    # raw central difference (I(c+1) - I(c-1)) / 2 for the fit
    cd = cv2.filter2D(I, cv2.CV_32F, np.array([[-0.5, 0.0, 0.5]], np.float32), borderType=cv2.BORDER_REPLICATE)
    cand = []
    kh = np.ones((1, 3), np.uint8)
    kv = np.ones((2 * max_gap + 1, 1), np.uint8) if max_gap > 0 else None
    for pol in (1, -1):
        m = peaks[pol].view(np.uint8)
        m = cv2.dilate(m, kh)
        if kv is not None:
            m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, kv)
        m &= good
        cols = np.nonzero(cv2.reduce(m, 0, cv2.REDUCE_SUM, dtype=cv2.CV_32S)[0] >= min_run)[0]
        if len(cols) == 0:
            continue
        c, r0, r1 = _runs(m[:, cols].astype(bool), min_run)
        for ci, a0, a1 in zip(cols[c], r0, r1):
            cand.append((pol, int(ci), int(a0), int(a1)))
    if not cand:
        return Edges.empty(noise)
    cand.sort(key=lambda t: -(t[3] - t[2]))
    out = []
    for pol, ci, r0, r1 in cand:
        # the fit uses the run without its ends, where floor and ceiling lines meet the edge
        trim = max(2, int(s.trim_frac * (r1 - r0)))
        f0, f1 = r0 + trim, r1 - trim
        n = f1 - f0
        lo, hi = max(ci - 3, 1), min(ci + 4, W - 1)
        prof = cd[f0:f1, lo:hi].sum(axis=0, dtype=np.float64) / n * pol
        # the peak among ci-1..ci+1, a local maximum of the profile
        j0 = ci - 1 - lo
        win = prof[max(j0, 0): j0 + 3]
        if len(win) == 0:
            continue
        j = max(j0, 0) + int(np.argmax(win))
        if j <= 0 or j >= len(prof) - 1:
            continue
        am, b, cp = prof[j - 1], prof[j], prof[j + 1]
        den = am - 2.0 * b + cp
        # a step of contrast C peaks at b = C / 2 (a little less once resampled)
        if not (b > am and b >= cp and den < 0) or b < 0.45 * s.min_contrast:
            continue
        if -0.5 * den < s.min_sharpness * b:      # a smooth shading ramp, not a step
            continue
        if n < 2 or b < s.min_snr * noise / np.sqrt(2.0 * n):   # not significant against the noise
            continue
        p = lo + j
        x = p + (am - cp) / (2.0 * den)
        # another piece of an edge already found (the edge against another background, perhaps of
        # the other polarity): one edge, the longest run's fit, the union of the extents
        dup = [e for e in out if abs(x - e[1]) < s.dedup_px]
        if dup:
            e = dup[0]
            e[2], e[3] = min(e[2], r0), max(e[3], r1)
            continue
        grad = np.array([(cp - b), (am - cp), (b - am)]) / den ** 2
        C = (noise ** 2 / n) * np.array([[0.5, 0.0, -0.25], [0.0, 0.5, 0.0], [-0.25, 0.0, 0.5]])
        var_fit = float(grad @ C @ grad)
        # shape term: a profile that is not a clean step (shading ramp, blur, a neighbour) makes
        # the location ambiguous; measure it as the disagreement with the 5-tap centroid
        # (signed taps: an opposite lobe beside the step, like a round post's dark limb, pulls the
        # parabola and shows up here)
        if s.shape_weight > 0 and 2 <= j <= len(prof) - 3:
            w5 = prof[j - 2: j + 3]
            xc = p + float(np.dot(w5, np.arange(-2, 3)) / max(w5.sum(), 0.5 * b))
            var_fit += (s.shape_weight * (xc - x)) ** 2
        pr = int(round(x))
        gl = I[f0:f1, max(pr - 4, 0): max(pr - 1, 1)].mean(dtype=np.float64)
        gr = I[f0:f1, min(pr + 2, W - 1): min(pr + 5, W)].mean(dtype=np.float64)
        out.append([pol, x, r0, r1, var_fit, float(gl), float(gr), float(b)])
    if not out:
        return Edges.empty(noise)
    # shoulders: a weak extremum right beside a much stronger step (shading halo, a limb) is no edge
    keep = []
    for e in out:
        if any(o is not e and o[0] != e[0] and abs(o[1] - e[1]) < s.shoulder_px and o[7] > s.shoulder_ratio * e[7]
               and o[2] < e[3] and e[2] < o[3] for o in out):
            continue
        keep.append(e)
    out = sorted(keep, key=lambda e: e[1])
    pol = np.array([e[0] for e in out], dtype=np.int8)
    col = np.array([e[1] for e in out])
    r0 = np.array([e[2] for e in out], dtype=float) * rb                # image rows
    r1 = np.array([e[3] for e in out], dtype=float) * rb - 1.0
    var = np.array([e[4] for e in out])
    gl = np.array([e[5] for e in out])
    gr = np.array([e[6] for e in out])
    strength = np.array([e[7] for e in out])
    crowded = np.zeros(len(out), dtype=bool)
    for i in range(len(out)):
        near = (np.abs(col - col[i]) < s.min_separation) & (r0 <= r1[i]) & (r0[i] <= r1)
        near[i] = False
        crowded[i] = bool(np.any(near))
    sigma = np.sqrt(var + s.sigma_floor ** 2 + np.where(crowded, s.crowded_sigma ** 2, 0.0))
    if s.fixed_sigma >= 0:
        sigma = np.full(len(out), float(s.fixed_sigma))
    return Edges(column=col, sigma=sigma, row_top=r0, row_bottom=r1, polarity=pol, contrast=gr - gl,
                 grey_left=gl, grey_right=gr, strength=strength, crowded=crowded, noise=float(noise))
