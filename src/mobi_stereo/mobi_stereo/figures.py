"""The paper's Fig 9: error ellipses of the stereo points of one view (matplotlib, Agg). Pure.

``fig9(path, xy, cov, truth_xy=None, walls=None)`` draws, in base_link (x forward up the page,
y left), each point's 95 % ellipse (chi2_2 = 5.99: semi-axes sqrt(5.99 lambda_i) along the
eigenvectors of its covariance) at true scale, and again magnified ``magnify`` times so their
shape (long and narrow in depth, growing with Z^2) can be seen; optional truth points and wall
segments (k, 4) in base_link.
"""
from __future__ import annotations

import numpy as np

CHI2_2_95 = 5.991


def ellipse_points(mean: np.ndarray, cov: np.ndarray, k2: float = CHI2_2_95, n: int = 64) -> np.ndarray:
    """(n, 2) points of {p : (p - mean)^T cov^-1 (p - mean) = k2}."""
    w, V = np.linalg.eigh(cov)
    t = np.linspace(0.0, 2.0 * np.pi, n)
    circle = np.column_stack([np.cos(t), np.sin(t)]) * np.sqrt(np.maximum(w, 0.0) * k2)
    return mean + circle @ V.T


def fig9(path, xy: np.ndarray, cov: np.ndarray, truth_xy: np.ndarray | None = None,
         walls: np.ndarray | None = None, magnify: float = 5.0, title: str = "",
         xlim=(-0.5, 16.0), ylim=(-3.0, 3.0)) -> None:
    """Save the figure to ``path``; ``xlim``/``ylim`` the base_link window shown [m]."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 9), sharey=True)
    for ax, mag in zip(axes, (1.0, magnify)):
        if walls is not None:
            for x0, y0, x1, y1 in walls:
                ax.plot([-y0, -y1], [x0, x1], color="0.6", lw=1.0)
        if truth_xy is not None and len(truth_xy):
            ax.plot(-truth_xy[:, 1], truth_xy[:, 0], "k+", ms=6, label="truth")
        for p, C in zip(xy, cov):
            e = ellipse_points(p, C * mag * mag)
            ax.plot(-e[:, 1], e[:, 0], "b-", lw=0.8)
        ax.plot(-xy[:, 1], xy[:, 0], "b.", ms=3, label="stereo")
        ax.plot([0], [0], "r^", ms=8, label="robot")
        ax.set_aspect("equal")
        ax.set_xlim(-ylim[1], -ylim[0])
        ax.set_ylim(*xlim)
        ax.set_xlabel("-y (right) [m], base_link")
        ax.set_title(f"95 % ellipses x{mag:g}" if mag != 1 else "95 % ellipses, true scale")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("x (forward) [m], base_link")
    axes[0].legend(loc="lower right")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
