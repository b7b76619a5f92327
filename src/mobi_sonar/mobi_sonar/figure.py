"""A Fig 7 replica of any scan (paper §4.3): every reading on its sensor's axis, the extracted lines
and corners with their covariance ellipses, the free space, the specular readings marked. Pure
(numpy + matplotlib, no rclpy): it takes the arrays of :mod:`mobi_sonar.features` and writes a PNG.
"""
from __future__ import annotations

import math

import numpy as np

from .features import Features, ScanData

__all__ = ["plot_scan", "ellipse_points"]


def ellipse_points(mean, cov, k: float = 2.0, n: int = 48) -> np.ndarray:
    """Points (n, 2) of the k-sigma ellipse of a 2-D Gaussian (from the eigen-decomposition)."""
    w, v = np.linalg.eigh(0.5 * (np.asarray(cov, float) + np.asarray(cov, float).T))
    w = np.sqrt(np.maximum(w, 0.0))
    a = np.linspace(0, 2 * math.pi, n)
    return np.asarray(mean, float) + k * (np.column_stack([np.cos(a) * w[0], np.sin(a) * w[1]]) @ v.T)


def plot_scan(scan: ScanData, feats: Features, path, title: str = "Rotational sonar scan (paper Fig 7)",
              world_segments=None, view: float | None = None) -> None:
    """Write the figure to ``path`` (PNG). ``world_segments`` (N, 4) in the scan frame: drawn thin and
    grey as a reference when known (a simulated run); never needed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 8), dpi=110)
    spec = set(int(i) for i in feats.specular)
    patches = set(int(i) for i in feats.patch_readings)
    if len(feats.free_space) >= 3:
        ax.fill(feats.free_space[:, 0], feats.free_space[:, 1], color="#d8f0d8", zorder=0, label="free space")
    if world_segments is not None:
        for s in np.asarray(world_segments, float).reshape(-1, 4):
            ax.plot([s[0], s[2]], [s[1], s[3]], color="0.75", lw=1.0, zorder=1)
    fin = np.isfinite(scan.range)
    ends = scan.origin + np.where(fin, scan.range, 0.0)[:, None] * np.column_stack([np.cos(scan.bearing), np.sin(scan.bearing)])
    for p in np.nonzero(fin)[0][:: max(1, int(fin.sum() // 1500))]:      # thin the axes of big scans
        ax.plot([scan.origin[p, 0], ends[p, 0]], [scan.origin[p, 1], ends[p, 1]], color="0.88", lw=0.3, zorder=1)
    idx = scan.index
    kinds = np.array(["s" if int(i) in spec else "p" if int(i) in patches else "f" for i in idx])
    for k, colour, label, marker in (("f", "tab:blue", "reading in a feature", "o"),
                                     ("p", "tab:gray", "unexplained (chord patch)", "o"),
                                     ("s", "tab:red", "specular / multipath", "x")):
        m = fin & (kinds == k)
        if m.any():
            style = {"facecolors": "none", "edgecolors": colour} if marker == "o" else {"color": colour}
            ax.scatter(ends[m, 0], ends[m, 1], s=9, marker=marker, lw=0.6, zorder=3, label=label, **style)
    for ln in feats.lines:
        n = np.array([math.cos(ln.alpha), math.sin(ln.alpha)])
        t = np.array([-n[1], n[0]])
        base = ln.rho * n
        u0, u1 = float((ln.start - base) @ t), float((ln.end - base) @ t)
        ext = max(0.3, abs(u1 - u0))
        a, b = base + (min(u0, u1) - 0.3 * ext) * t, base + (max(u0, u1) + 0.3 * ext) * t
        ax.plot([a[0], b[0]], [a[1], b[1]], color="tab:orange" if ln.may_be_corner else "black",
                ls="--" if ln.may_be_corner else "-", lw=2.0, zorder=4)
    for c in feats.corners:
        e = ellipse_points(c.point, c.cov)
        ax.plot(e[:, 0], e[:, 1], color="tab:orange" if c.ambiguous else "tab:purple",
                ls="--" if c.ambiguous else "-", lw=1.2, zorder=5)
        ax.plot(*c.point, marker="^" if not c.ambiguous else "v", color="tab:purple" if not c.ambiguous else "tab:orange",
                ms=7, zorder=5)
    C = np.mean(scan.pose[:, :2], axis=0) if len(scan) else np.zeros(2)
    ax.add_patch(plt.Circle(C, 0.325, color="black", fill=False, lw=1.0, zorder=6))
    ax.plot([], [], color="black", lw=2, label="wall (line fit)")
    ax.plot([], [], color="tab:orange", ls="--", lw=2, label="one beam wide: wall or corner")
    ax.plot([], [], color="tab:purple", marker="^", ls="-", label="corner / dihedral (2-sigma)")
    if view is None:
        span = ends[fin] if fin.any() else np.zeros((1, 2))
        view = float(min(8.0, max(2.0, np.percentile(np.hypot(*(span - C).T), 90) + 0.5)))
    ax.set_xlim(C[0] - view, C[0] + view)
    ax.set_ylim(C[1] - view, C[1] + view)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (scan frame)")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{title}\n{len(scan)} readings: {len(feats.lines)} lines, {len(feats.corners)} corners, "
                 f"{len(feats.specular)} specular, {len(feats.patches)} patches")
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
