"""Figures of the Fig 11 experiment (matplotlib, Agg): Fig 11 replica, Fig 10, Fig 4."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from mobi_common import se2

from .frames import transform_point

__all__ = ["ellipse", "fig11", "fig10", "fig4"]

_MARKERS = ["o", "s", "^", "v", "D", "P", "X", "*", "<", ">"]


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def ellipse(mean, cov, k: float = 2.0, n: int = 60) -> np.ndarray:
    """(n, 2) points of the k-sigma ellipse of a 2-D Gaussian, from the eigen-decomposition."""
    w, V = np.linalg.eigh(np.asarray(cov, float)[:2, :2])
    t = np.linspace(0, 2 * math.pi, n)
    return np.asarray(mean[:2], float) + (V @ (k * np.sqrt(np.maximum(w, 0))[:, None] * np.array([np.cos(t), np.sin(t)]))).T


def _walls(ax, world, X0, poses):
    segs = world.segments
    c, s = math.cos(X0[2]), math.sin(X0[2])

    def f0(p):
        d = p - X0[:2]
        return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])
    a, b = f0(segs[:, :2]), f0(segs[:, 2:])
    lo, hi = poses[:, 0].min() - 3, poses[:, 0].max() + 4
    for p, q in zip(a, b):
        if max(p[0], q[0]) > lo and min(p[0], q[0]) < hi and max(abs(p[1]), abs(q[1])) < 3:
            ax.plot([p[0], q[0]], [p[1], q[1]], color="0.8", lw=1, zorder=0)


def _robot(ax, pose, marker, color):
    ax.add_patch(__import__("matplotlib").patches.Circle(pose[:2], 0.325, fill=False, color=color, lw=0.6))
    ax.plot(pose[0], pose[1], marker, color=color, ms=5)
    ax.plot([pose[0], pose[0] + 0.3 * math.cos(pose[2])], [pose[1], pose[1] + 0.3 * math.sin(pose[2])], color=color, lw=0.8)


def fig11(r: dict, world, path: Path) -> Path:
    """(a) points placed by odometry, marker = the stop they were seen from; (b) after the pairwise
    filter: merged points (seen from > 1 stop) as squares, once-seen as circles; truth walls grey."""
    plt = _plt()
    prob, est, truth = r["problem"], r["estimates"], r["truth_poses"]
    X0 = r["run"]["poses"][0]
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(11, 7.5), sharex=True)
    odo = est["odometry"]
    for o in prob.observations:
        p = transform_point(odo.poses[o.frame], o.mean)
        ax.plot(p[0], p[1], _MARKERS[o.frame % len(_MARKERS)], color=f"C{o.frame % 10}", ms=4, mfc="none")
    for i, pose in enumerate(odo.poses):
        _robot(ax, pose, _MARKERS[i % len(_MARKERS)], f"C{i % 10}")
    ax.plot(truth[:, 0], truth[:, 1], "k+", ms=8, label="true stops")
    _walls(ax, world, X0, truth)
    ax.set_title(f"(a) odometry only (seed {r['seed']}): final error {100 * r['scores']['odometry']['final_pos_err_m']:.1f} cm")
    pw = est["pairwise"]
    for t, (p, C) in pw.points.items():
        merged = t in r["merged"]
        bx.plot(p[0], p[1], "s" if merged else "o", color="C3" if merged else "C0", ms=5 if merged else 4, mfc="none")
    for i, pose in enumerate(pw.poses):
        _robot(bx, pose, _MARKERS[i % len(_MARKERS)], f"C{i % 10}")
        bx.plot(*ellipse(pose, pw.pose_covs[i], 2.0).T, color=f"C{i % 10}", lw=0.6)
    bx.plot(truth[:, 0], truth[:, 1], "k+", ms=8)
    _walls(bx, world, X0, truth)
    bx.plot([], [], "s", color="C3", mfc="none", label="merged (seen from > 1 stop)")
    bx.plot([], [], "o", color="C0", mfc="none", label="seen from one stop")
    bx.legend(loc="upper right", fontsize=8)
    bx.set_title(f"(b) pairwise Kalman filter: final error {100 * r['scores']['pairwise']['final_pos_err_m']:.1f} cm")
    for a in (ax, bx):
        a.set_aspect("equal")
        a.set_ylabel("y in F_0 [m]")
    bx.set_xlabel("x in F_0 [m] (scale: 1 m grid)")
    for a in (ax, bx):
        a.grid(True, lw=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def fig10(r: dict, path: Path) -> Path:
    """(left) one merge as in Fig 10: the points of F_1 and of F_2 (compounded through the prior
    T_12) with 2σ ellipses, P_2 before (odometry) and after the merge; (right) per stop the 1σ of
    the motion T_{i-1,i} before and after."""
    plt = _plt()
    prob = r["problem"]
    steps = [st for st in r["estimates"]["pairwise"].info["steps"] if "prior" in st]
    k = max(range(len(steps)), key=lambda j: len(steps[j]["matched"]))
    st = steps[k]
    i = st["frame"]
    (T0, C0), (T1, C1) = st["prior"], st["posterior"]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 4.8))
    for o in prob.observations:
        if o.frame == i - 1 and o.track in st["matched"]:
            ax.plot(*ellipse(o.mean, o.cov, 2).T, color="C0", lw=0.8)
            ax.plot(*o.mean, "o", color="C0", ms=3)
        if o.frame == i and o.track in st["matched"]:
            from .frames import transform_point_jacobians
            gT, gp = transform_point_jacobians(T0, o.mean)
            p = transform_point(T0, o.mean)
            ax.plot(*ellipse(p, gT @ C0 @ gT.T + gp @ o.cov @ gp.T, 2).T, color="C1", lw=0.8)
            ax.plot(*p, "^", color="C1", ms=3)
    ax.plot(*ellipse(T0, C0, 2).T, color="C1", lw=1.5, label="P_2 from odometry (2σ)")
    ax.plot(*ellipse(T1, C1, 2).T, color="C2", lw=1.5, label="P_2 after the merge (2σ)")
    ax.plot(0, 0, "ks", label="P_1")
    ax.plot([], [], "o", color="C0", label="C_j1 seen from P_1")
    ax.plot([], [], "^", color="C1", label="C_j2 compounded into F_1")
    ax.set_aspect("equal")
    ax.legend(fontsize=7, loc="best")
    ax.set_title(f"merging the views of stops {i - 1} and {i} ({len(st['matched'])} points)")
    ax.set_xlabel("x in F_%d [m]" % (i - 1))
    sp = np.array([np.sqrt(np.diag(s["prior"][1])) for s in steps])
    so = np.array([np.sqrt(np.diag(s["posterior"][1])) for s in steps])
    x = np.arange(1, len(steps) + 1)
    for j, (lab, sc) in enumerate((("x [cm]", 100), ("y [cm]", 100), ("φ [mrad]", 1000))):
        bx.semilogy(x, sc * sp[:, j], "o--", color=f"C{j}", label=f"σ {lab} odometry")
        bx.semilogy(x, sc * so[:, j], "s-", color=f"C{j}", label=f"σ {lab} merged")
    bx.set_xlabel("stop i (motion T_{i-1,i})")
    bx.set_title("motion uncertainty before and after the merge")
    bx.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def fig4(r: dict, path: Path) -> Path:
    """The frame graph (Fig 4): frames F_i (pairwise poses, 2σ ellipses), links T_{i-1,i}, readings
    S_j attached to the frame they were taken in; a point read from several frames joins them."""
    plt = _plt()
    prob = r["problem"]
    pw = r["estimates"]["pairwise"]
    fig, ax = plt.subplots(figsize=(11, 4.5))
    for i, pose in enumerate(pw.poses):
        ax.plot(*ellipse(pose, pw.pose_covs[i], 2).T, color="C0", lw=1)
        ax.annotate(f"F_{i}", pose[:2], xytext=(0, -14), textcoords="offset points", ha="center", fontsize=8)
        if i:
            a = pw.poses[i - 1]
            ax.annotate("", pose[:2], a[:2], arrowprops=dict(arrowstyle="->", color="C0"))
    for t, ks in prob.tracks().items():
        p = pw.points[t][0]
        frames = sorted({prob.observations[k].frame for k in ks})
        for f in frames:
            ax.plot([pw.poses[f][0], p[0]], [pw.poses[f][1], p[1]], color="C1" if len(frames) > 1 else "0.8", lw=0.4)
        ax.plot(*p, "s" if len(frames) > 1 else "o", color="C3" if len(frames) > 1 else "0.5", ms=3)
    ax.set_aspect("equal")
    ax.set_title("frames linked by uncertain transforms; readings attached to their frames (orange: one point, several frames)")
    ax.set_xlabel("x in F_0 [m]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)
