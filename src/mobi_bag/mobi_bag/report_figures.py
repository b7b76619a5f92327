"""The figures of ``mobi report`` (matplotlib, Agg), drawn from a :class:`mobi_bag.report.RunData`.

The paper's figures reuse their packages' drawing code: Fig 7 is :func:`mobi_sonar.figure.plot_scan`
of the scan re-interpreted by :mod:`mobi_sonar.features` (as ``mobi sonar figure``), Fig 9 is
:func:`mobi_stereo.figures.fig9`, and every ellipse is :func:`mobi_worldmodel.figures.ellipse`.
The route, Fig 10 from a bag, the Fig 11 replica from the map message, the events and the rates
are drawn here. Each figure that fails or lacks its topic is left out and listed with the reason.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from mobi_common import se2

from . import report_metrics as RM
from .report import _frame_poses
from .storage import NS

__all__ = ["draw_all"]


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _ellipse(mean, cov, k=2.0):
    from mobi_worldmodel.figures import ellipse
    return ellipse(np.asarray(mean, float), np.asarray(cov, float)[:2, :2], k)


def _truth_in_map(run):
    t, p, _ = run.truth.arrays()
    if not len(t):
        return t, p
    x0 = p[0]
    return t, np.array([RM.in_start_frame(x0, q) for q in p])


def _map_objects(ax, wm, walls_label=True):
    """Walls (segments) and doors (centres) of a WorldModel in map."""
    first_w = first_d = True
    for o in wm.objects:
        g = np.asarray(o.geometry, float)
        if o.kind == 2 and len(g) >= 4:             # wall
            ax.plot(g[0::2][:2], g[1::2][:2], color="0.35", lw=2.0, zorder=1,
                    label="walls found" if first_w and walls_label else None)
            first_w = False
        elif o.kind == 3 and len(g) >= 2:           # door
            ax.plot(g[0], g[1], "D", color="tab:brown", ms=6, mfc="none", zorder=2,
                    label="doors found" if first_d else None)
            first_d = False


def _pose_at(series_t, series_p, t):
    if not len(series_t):
        return None
    i = min(len(series_t) - 1, int(np.searchsorted(series_t, t)))
    return series_p[i]


def fig_route(run, m, path):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(12, 7))
    ot, op, _ = run.odom.arrays()
    ft, fp, _ = run.filtered.arrays()
    tt, tp = _truth_in_map(run)
    if run.maps:
        _map_objects(ax, run.maps[-1][1])
    if len(tp):
        ax.plot(tp[:, 0], tp[:, 1], color="k", lw=1.2, label="truth (sim/ground_truth)")
    if len(op):
        ax.plot(op[:, 0], op[:, 1], color="tab:orange", lw=1.0, label="odometry alone (odom)")
    if len(fp):
        ax.plot(fp[:, 0], fp[:, 1], color="tab:green", lw=1.0, label="filtered (worldmodel/pose)")
    for i, (t, pts) in enumerate(run.routes):
        if len(pts):
            last = i == len(run.routes) - 1
            ax.plot(pts[:, 0], pts[:, 1], "--o", color="tab:blue", ms=4, lw=1.0 if last else 0.6,
                    alpha=1.0 if last else 0.4, label="planned route (planner/route)" if last else None)
    for s in m.get("stops", []):
        X = s["after_pose"]
        ax.plot(X[0], X[1], "^", color="tab:green", ms=7)
        ax.annotate(s["frame"], X[:2], xytext=(3, 6), textcoords="offset points", fontsize=7)
    fin = m.get("final")
    if fin and fin["truth"]:
        tr = fin["truth"]
        ax.plot(tr["x"], tr["y"], "k*", ms=11, label="final truth")
    ev_t = [t for t, e in run.estops if e.active] + [t for t, c in run.contacts if c.contacts]
    for k, t in enumerate(ev_t):
        p = _pose_at(ot, op, t)
        if p is not None:
            ax.plot(p[0], p[1], "rX", ms=10, label="e-stop / contact" if k == 0 else None)
    ax.set_aspect("equal")
    ax.grid(True, lw=0.3)
    ax.set_xlabel("x in map [m] (map = odom = the start frame)")
    ax.set_ylabel("y in map [m]")
    title = "Route and poses"
    if fin and fin.get("filtered") and fin["filtered"]["error"]:
        title += (f": final error to truth, odometry {fin['odometry']['error']['pos_cm']:.1f} cm, "
                  f"filtered {fin['filtered']['error']['pos_cm']:.1f} cm")
    ax.set_title(title)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_sonar(run, m, out: Path, all_scans: bool = False) -> dict:
    """Fig 7 of the last scan (fig7_sonar.png), of every scan with ``all_scans``
    (fig7_sonar_<i>.png); every scan is interpreted and counted in m['sonar']['per_scan']."""
    from mobi_common.description import load_robot
    from mobi_sonar.convert import scan_arrays
    from mobi_sonar.features import InterpretSettings, Rejected, Ring, interpret, prepare
    from mobi_sonar.figure import plot_scan

    ring = Ring.from_robot(load_robot())
    s = InterpretSettings()
    figs, per = {}, []
    n = len(run.scans)
    for i, (t, msg) in enumerate(run.scans):
        name = "fig7_sonar" if i == n - 1 else f"fig7_sonar_{i}"
        try:
            data = prepare(*scan_arrays(msg), ring, s)
            feats = interpret(data, ring, s)
        except Rejected as e:
            per.append({"frame": msg.header.frame_id, "t_s": t / NS, "readings": len(msg.readings),
                        "rejected": str(e), "lines": 0, "walls": 0, "corners": 0, "specular": 0})
            continue
        row = {"frame": msg.header.frame_id, "t_s": t / NS, "readings": len(data),
               "lines": len(feats.lines), "walls": sum(1 for ln in feats.lines if not ln.may_be_corner),
               "corners": len(feats.corners), "specular": len(feats.specular), "figure": None}
        per.append(row)
        if not all_scans and i != n - 1:
            continue
        path = out / f"{name}.png"
        row["figure"] = path.name
        plot_scan(data, feats, path, title=f"Fig 7: rotational scan {msg.header.frame_id} "
                                           f"({i + 1} of {n}, {t / NS:.1f} s)")
        figs[name] = str(path)
    m["sonar"]["per_scan"] = per
    return figs


def fig_stereo(run, m, path):
    from mobi_stereo.figures import fig9

    t, best = max(run.verticals, key=lambda tv: len(tv[1].edges))
    xy = np.array([[e.x, e.y] for e in best.edges]).reshape(-1, 2)
    cov = np.array([list(e.covariance) for e in best.edges]).reshape(-1, 2, 2)
    stamp = best.header.stamp.sec * NS + best.header.stamp.nanosec
    truth = run.truth_verticals.get(stamp)
    txy = np.array([[e.x, e.y] for e in truth.edges]).reshape(-1, 2) if truth is not None else None
    pts = xy if txy is None or not len(txy) else np.vstack([xy, txy])
    xlim = (min(-0.5, float(pts[:, 0].min()) - 0.5), max(2.0, float(pts[:, 0].max()) + 0.5))
    ylim = (min(-1.0, float(pts[:, 1].min()) - 0.5), max(1.0, float(pts[:, 1].max()) + 0.5))
    fig9(path, xy, cov, truth_xy=txy, title=f"Fig 9: stereo view at {stamp / NS:.2f} s, pan "
         f"{math.degrees(best.pan):.0f} deg, {len(xy)} edges" + ("" if txy is None else " (+: truth)"),
         xlim=xlim, ylim=ylim)
    m["stereo"]["figure_view"] = {"t_s": t / NS, "pan_deg": math.degrees(best.pan), "edges": len(xy),
                                  "truth_edges": None if txy is None else len(txy)}


def fig_uncertainty(run, m, path):
    plt = _plt()
    st = [s for s in m["stops"]]
    fig, (ax, bx, cx) = plt.subplots(1, 3, figsize=(17, 5.2), gridspec_kw={"width_ratios": [1.4, 1, 1.2]})
    mag = 10.0
    for s in st:
        X = np.array(s["after_pose"])
        if s["before_pose"] is not None:
            B = np.array(s["before_pose"])
            e = _ellipse(B, np.array(s["before_cov"]) * mag * mag)
            ax.plot(e[:, 0], e[:, 1], "--", color="tab:orange", lw=1.0)
            ax.plot(B[0], B[1], "o", color="tab:orange", ms=3)
        e = _ellipse(X, np.array(s["after_cov"]) * mag * mag)
        ax.plot(e[:, 0], e[:, 1], "-", color="tab:green", lw=1.2)
        ax.plot(X[0], X[1], "^", color="tab:green", ms=4)
        ax.annotate(s["frame"], X[:2], xytext=(2, -12), textcoords="offset points", fontsize=7)
    if run.maps and run.maps[-1][1].points:
        pts = np.array([[p.position.x, p.position.y] for p in run.maps[-1][1].points])
        ax.plot(pts[:, 0], pts[:, 1], ".", color="0.6", ms=3)
    ax.plot([], [], "--", color="tab:orange", label=f"before the merge: odometry prediction (2σ x{mag:g})")
    ax.plot([], [], "-", color="tab:green", label=f"after the merge (2σ x{mag:g})")
    ax.plot([], [], ".", color="0.6", label="map points")
    ax.set_aspect("equal")
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=7, loc="best")
    ax.set_xlabel("x in map [m]")
    ax.set_title("Fig 10: each stop's pose before and after merging")
    idx = [i for i, s in enumerate(st) if s["before"] is not None]
    x = np.arange(len(st))
    for j, (key, lab) in enumerate((("sigma_x_cm", "σx [cm]"), ("sigma_y_cm", "σy [cm]"),
                                    ("sigma_theta_deg", "σθ [deg]"))):
        if idx:
            bx.semilogy([x[i] for i in idx], [st[i]["before"][key] for i in idx], "o--", color=f"C{j}",
                        label=f"{lab} before")
        af = [(i, s["after"][key]) for i, s in enumerate(st) if s["after"][key] > 0]   # F_0 = map: exact
        if af:
            bx.semilogy([a for a, _ in af], [b for _, b in af], "s-", color=f"C{j}", label=f"{lab} after")
        od = [(i, s["odometry"][key]) for i, s in enumerate(st) if s["odometry"] and s["odometry"][key] > 0]
        if od:
            bx.semilogy([a for a, _ in od], [b for _, b in od], ":", color=f"C{j}", alpha=0.6,
                        label=f"{lab} odometry alone")
    bx.set_xticks(x)
    bx.set_xticklabels([s["frame"] for s in st], fontsize=7)
    bx.set_title("1σ at each stop")
    bx.legend(fontsize=6, ncol=1)
    bx.grid(True, lw=0.3, which="both")
    for series, lab, col in ((run.filtered, "filtered (worldmodel/pose)", "tab:green"),
                             (run.odom, "odometry alone (odom)", "tab:orange")):
        t, _, c = series.arrays()
        if len(t):
            big = np.sqrt(np.maximum(np.linalg.eigvalsh(c[:, :2, :2])[:, -1], 0.0))
            cx.semilogy(t / NS, np.maximum(100 * big, 0.01), color=col, lw=1.0, label=lab)
    for s in st:
        cx.axvline(s["t_s"], color="0.7", lw=0.6)
    cx.set_xlabel("bag time [s] (grey: a merge)")
    cx.set_ylabel("1σ position, major axis [cm] (floor 0.01)")
    cx.set_title("position uncertainty over the run")
    cx.legend(fontsize=7)
    cx.grid(True, lw=0.3, which="both")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_map(run, m, path):
    plt = _plt()
    t, wm = run.maps[-1]
    fig, ax = plt.subplots(figsize=(12, 6.5))
    _map_objects(ax, wm)
    tt, tp = _truth_in_map(run)
    if len(tp):
        ax.plot(tp[:, 0], tp[:, 1], color="0.75", lw=0.8, label="truth path (sim/ground_truth)")
    n_once = n_merged = 0
    for p in wm.points:
        C = np.asarray(p.position.covariance, float).reshape(2, 2)
        xy = np.array([p.position.x, p.position.y])
        merged = p.observations > 1
        e = _ellipse(xy, C)
        col = "C3" if merged else "C0"
        ax.plot(e[:, 0], e[:, 1], color=col, lw=0.6)
        ax.plot(xy[0], xy[1], "s" if merged else "o", color=col, ms=5 if merged else 4, mfc="none")
        n_merged += merged
        n_once += not merged
    for name, (X, C) in _frame_poses(wm).items():
        e = _ellipse(X, C)
        ax.plot(e[:, 0], e[:, 1], color="tab:green", lw=0.8)
        ax.add_patch(plt.Circle(X[:2], 0.325, fill=False, color="tab:green", lw=0.5))
        ax.plot([X[0], X[0] + 0.3 * math.cos(X[2])], [X[1], X[1] + 0.3 * math.sin(X[2])], color="tab:green", lw=0.8)
        ax.annotate(name, X[:2], xytext=(0, -14), textcoords="offset points", ha="center", fontsize=7)
    ax.plot([], [], "s", color="C3", mfc="none", label=f"merged, seen from > 1 stop ({n_merged})")
    ax.plot([], [], "o", color="C0", mfc="none", label=f"seen from one stop ({n_once})")
    ax.plot([], [], color="tab:green", label="frames F_i (2σ)")
    ax.set_aspect("equal")
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=8, loc="best")
    ax.set_xlabel("x in map [m]")
    ax.set_ylabel("y in map [m]")
    ax.set_title(f"Fig 11 replica: the map at {t / NS:.1f} s, {len(wm.frames)} frames, "
                 f"{len(wm.points)} points (2σ ellipses)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_events(run, m, path):
    plt = _plt()
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(12, 5.5), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    end = (run.bag.end or 0) / NS
    start = (run.bag.start or 0) / NS
    for p in m["events"]["bumper_presses"]:
        e = end if p["end_s"] is None else p["end_s"]
        ax.plot([p["start_s"], max(e, p["start_s"] + 0.05)], [p["bumper"], p["bumper"]], color="tab:red", lw=6)
    for t, c in run.contacts:
        for k in c.contacts:
            for b in k.bumpers:
                ax.plot(t / NS, b, "kx", ms=6)
    ax.set_yticks(range(12))
    ax.set_yticklabels([f"bumper_{k}" for k in range(12)], fontsize=7)
    ax.set_ylim(-0.5, 11.5)
    ax.set_title(f"Bumpers pressed (red), contacts interpreted (x): {len(m['events']['bumper_presses'])} presses, "
                 f"{m['events']['contacts']} contacts")
    ax.grid(True, lw=0.3)
    # e-stop state as a step function
    ts, vs = [start], [0]
    for t, e in run.estops:
        ts.append(t / NS)
        vs.append(1 if e.active else 0)
    ts.append(end)
    vs.append(vs[-1])
    bx.step(ts, vs, where="post", color="tab:red")
    for t, e in run.estops:
        if e.active:
            bx.annotate(e.reason_text or f"reason {e.reason}", (t / NS, 1), fontsize=7)
    bx.set_yticks([0, 1])
    bx.set_yticklabels(["clear", "latched"])
    bx.set_ylim(-0.2, 1.3)
    bx.set_xlabel("bag time [s]")
    bx.set_title(f"base/estop ({m['events']['estop_messages']} messages, {m['events']['estop_latched']} latched)")
    bx.set_xlim(start, max(end, start + 1))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_rates(run, m, path):
    plt = _plt()
    names = [n for n, s in m["topics"].items()]
    k = len(names)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(15, 0.32 * k + 2), sharey=True,
                                 gridspec_kw={"width_ratios": [1, 2.2]})
    y = np.arange(k)
    rates = [max(m["topics"][n]["rate_hz"], 1e-3) for n in names]
    ax.barh(y, rates, color=["tab:red" if m["topics"][n]["gaps"] else "tab:blue" for n in names])
    ax.set_xscale("log")
    for i, n in enumerate(names):
        s = m["topics"][n]
        ax.annotate(f"{s['count']}" + (f", {s['gaps']} gaps" if s["gaps"] else ""), (rates[i], i),
                    xytext=(3, -3), textcoords="offset points", fontsize=6)
    ax.set_yticks(y)
    ax.set_yticklabels(names, fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel("mean rate [Hz] (red: gaps found)")
    ax.grid(True, lw=0.3, axis="x")
    for i, n in enumerate(names):
        tt = run.times[n]
        lt = np.asarray(tt.log, dtype=np.int64) / NS
        if not len(lt):
            continue
        step = max(1, len(lt) // 3000)
        bx.plot(lt[::step], np.full(len(lt[::step]), i), "|", color="tab:blue", ms=5, mew=0.5)
        s = m["topics"][n]
        if s["periodic"] and s["gaps"]:
            src = np.asarray(tt.stamp if s["period_source"] == "header stamp" else tt.log, dtype=np.int64) / NS
            d = np.diff(src)
            for j in np.nonzero(d > 2.5 * s["median_period_s"])[0][:200]:
                bx.plot([lt[j], lt[j + 1]], [i, i], color="tab:red", lw=3)
    bx.set_xlabel("bag time [s] (messages as logged; gaps in red)")
    bx.grid(True, lw=0.3, axis="x")
    fig.suptitle("Per-topic rates and losses")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def draw_all(run, m, out: Path, all_scans: bool = False) -> tuple[dict, dict]:
    """Draw every figure the bag has data for. Returns ({name: path}, {name: why not drawn})."""
    figs, skipped = {}, {}

    def one(name, need, fn):
        if need:
            skipped[name] = need
            return
        path = out / f"{name}.png"
        try:
            fn(run, m, path)
            figs[name] = str(path)
        except Exception as e:  # noqa: BLE001 - one figure must not lose the report
            skipped[name] = f"{type(e).__name__}: {e}"

    one("route", None if (len(run.odom) or len(run.filtered) or len(run.truth)) else
        "the bag has no odom, worldmodel/pose or sim/ground_truth", fig_route)
    if run.scans:
        try:
            figs.update(fig_sonar(run, m, out, all_scans))
        except Exception as e:  # noqa: BLE001
            skipped["fig7_sonar"] = f"{type(e).__name__}: {e}"
    else:
        skipped["fig7_sonar"] = "the bag has no sonar/scan"
    one("fig9_stereo", None if any(len(v.edges) for _, v in run.verticals) else
        "the bag has no stereo/verticals with edges", fig_stereo)
    one("fig10_uncertainty", None if m["stops"] else "the bag has no worldmodel/map", fig_uncertainty)
    one("fig11_map", None if run.maps else "the bag has no worldmodel/map", fig_map)
    one("events", None, fig_events)
    one("rates", None if m["topics"] else "the bag has no topic", fig_rates)
    order = ["route", "fig7_sonar", "fig9_stereo", "fig10_uncertainty", "fig11_map", "events", "rates"]

    def key(k):     # the last scan's Fig 7 first, the earlier scans after it
        return (order.index(k) if k in order else 1.5, int(k.rsplit("_", 1)[1]) if k not in order else 0)
    figs = {k: figs[k] for k in sorted(figs, key=key)}
    return figs, skipped
