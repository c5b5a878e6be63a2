"""Pictures of episodes and batches (PNG, matplotlib Agg).

* :func:`fig3`: the paper's Fig. 3 view: top view of the obstacles (exact cross-section at the
  flight altitude, black; the drone-radius margin dashed), the trajectory (blue), start (orange
  circle) and goal (orange star), positions every 2 s (blue dots) with the reference (red) and
  actual (pink) velocity vectors there; the guidance layer's stall detections (red X), escapes
  (green triangle) and scans in place (purple ring) where they happened.
* :func:`fig4`: the paper's Fig. 4 view: predicted collision score of the first (orange) and last
  (blue) shooting node over time, with the constraint's upper bound (red).
* :func:`batch_chart`: outcome rates per scenario and controller, 95 % Wilson intervals.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from tools.worlds.clearance import clearance

from .spec import EpisodeResult


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt



def _save(plt: Any, fig: Any, ax: Any, path: str | Path) -> Path:
    """Common finish of an episode figure: grid, layout, PNG at 110 dpi, figure closed."""
    ax.grid(alpha=0.3)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def fig3(res: EpisodeResult, path: str | Path, every_s: float = 2.0) -> Path:
    plt = _plt()
    a = res.log.arrays()
    p, t = a["p"], a["t"]
    start, goal = np.asarray(res.start), np.asarray(res.goal)
    pts_xy = np.vstack([p[:, :2], start[None, :2], goal[None, :2]])
    lo, hi = pts_xy.min(axis=0) - 2.5, pts_xy.max(axis=0) + 2.5
    step = 0.05
    xs, ys = np.arange(lo[0], hi[0], step), np.arange(lo[1], hi[1], step)
    gx, gy = np.meshgrid(xs, ys)
    z0 = float(start[2])
    scene = res.obstacles
    if scene is not None and len(getattr(scene, "obstacles", ())):
        d = clearance(scene, np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, z0)], 1)).reshape(gx.shape)
    else:
        d = np.full(gx.shape, np.inf)
    fig, ax = plt.subplots(figsize=(10, 10 * (hi[1] - lo[1]) / max(hi[0] - lo[0], 1e-6) + 1.2))
    if np.isfinite(d).any():
        ax.contourf(gx, gy, d, levels=[-1e9, 0.0], colors=["black"])
        r = res.spec.get("drone_radius", 0.215)
        ax.contour(gx, gy, d, levels=[r], colors=["0.5"], linestyles="dashed", linewidths=0.8)
    ax.plot(p[:, 0], p[:, 1], color="tab:blue", lw=1.8, label="trajectory")
    ax.plot(*start[:2], "o", color="tab:orange", ms=10, label="start")
    ax.plot(*goal[:2], "*", color="tab:orange", ms=16, label="goal")
    idx = [int(np.argmin(np.abs(t - s))) for s in np.arange(0.0, t[-1] + 1e-9, every_s)] if len(t) else []
    if idx:
        q = p[idx]
        ax.plot(q[:, 0], q[:, 1], "o", color="tab:blue", ms=5)
        vr, va = a["v_ref"][idx], a["v"][idx]
        kw = dict(angles="xy", scale_units="xy", scale=1.0, width=0.004)
        ax.quiver(q[:, 0], q[:, 1], vr[:, 0], vr[:, 1], color="red", label="reference velocity", **kw)
        ax.quiver(q[:, 0], q[:, 1], va[:, 0], va[:, 1], color="violet", label="actual velocity", **kw)
    _mark_events(ax, getattr(res, "events", []) or [])
    ax.set_aspect("equal")
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    s = res.spec
    ax.set_title(f"{res.scene_name} seed {s.get('seed')} - {s.get('controller')} at {s.get('speed')} m/s, "
                 f"sensing {s.get('sensing', 'ideal')}: "
                 f"{res.outcome} at t = {res.t_end:.1f} s (min gap {res.min_clearance:.2f} m)")
    ax.legend(loc="upper left", fontsize=8)
    return _save(plt, fig, ax, path)


# Guidance events on the top view: kind -> (marker, colour, label)
EVENT_MARKERS = {
    "stall": ("X", "red", "stall detected"),
    "escape": ("^", "tab:green", "escape (progress again)"),
    "scan": ("o", "tab:purple", "scan in place"),
}


def _mark_events(ax: Any, events: list[dict]) -> None:
    for kind, (marker, color, label) in EVENT_MARKERS.items():
        pts = np.array([e["p"][:2] for e in events if e.get("kind") == kind]).reshape(-1, 2)
        if len(pts):
            ax.plot(pts[:, 0], pts[:, 1], marker, color=color, ms=11, mfc="none" if kind == "scan"
                    else color, mew=2, ls="none", label=f"{label} ({len(pts)})", zorder=5)


def fig4(res: EpisodeResult, path: str | Path) -> Path:
    plt = _plt()
    a = res.log.arrays()
    fig, ax = plt.subplots(figsize=(10, 3.8))
    ax.plot(a["t"], a["score_first"], color="tab:orange", lw=1.2, label="first shooting node")
    ax.plot(a["t"], a["score_last"], color="tab:blue", lw=1.2, label="last shooting node")
    ax.axhline(res.score_bound, color="red", lw=1.2, label=f"upper bound {res.score_bound:.3g}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("predicted collision score")
    finite = np.concatenate([a["score_first"], a["score_last"]])
    finite = finite[np.isfinite(finite)]
    top = max(1.0, float(finite.max()) * 1.05) if finite.size else 1.0
    ax.set_ylim(0.0, top)
    viol = 100.0 * res.violation_steps / max(res.n_steps, 1)
    ax.set_title(f"{res.scene_name} seed {res.spec.get('seed')} - {res.spec.get('controller')}, sensing "
                 f"{res.spec.get('sensing', 'ideal')}: horizon above the bound in {viol:.1f} % of steps")
    ax.legend(loc="upper right", fontsize=8)
    return _save(plt, fig, ax, path)


def episode_figures(res: EpisodeResult, out_dir: Path, stem: str) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    if res.log is None or not res.log.t:
        return []
    return [fig3(res, out_dir / f"{stem}_fig3_topview.png"), fig4(res, out_dir / f"{stem}_fig4_scores.png")]


def batch_chart(groups: list[dict[str, Any]], path: str | Path) -> Path:
    plt = _plt()
    keys = sorted({(g["scenario"], g["speed"]) for g in groups})
    ctrls = [c for c in ("nmpc", "oracle", "no-avoidance") if any(g["controller"] == c for g in groups)]
    colors = {"nmpc": "tab:blue", "oracle": "tab:green", "no-avoidance": "tab:red"}
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    width = 0.8 / max(len(ctrls), 1)
    for j, metric in enumerate(("success", "collision")):
        ax = axes[j]
        for i, c in enumerate(ctrls):
            rates, err_lo, err_hi = [], [], []
            for k in keys:
                g = next((g for g in groups if (g["scenario"], g["speed"]) == k and g["controller"] == c), None)
                r = g[metric]["rate"] if g else np.nan
                lo, hi = g[metric]["ci95"] if g else (np.nan, np.nan)
                rates.append(100 * r)
                err_lo.append(max(0.0, 100 * (r - lo)))  # rounding can make these -1e-15
                err_hi.append(max(0.0, 100 * (hi - r)))
            x = np.arange(len(keys)) + (i - (len(ctrls) - 1) / 2) * width
            ax.bar(x, rates, width, yerr=[err_lo, err_hi], capsize=3, color=colors.get(c), label=c)
        ax.set_xticks(np.arange(len(keys)))
        ax.set_xticklabels([f"{s}\n{v} m/s" for s, v in keys])
        ax.set_ylim(0, 105)
        ax.set_ylabel(f"{metric} rate [%] (95 % Wilson CI)")
        ax.grid(axis="y", alpha=0.3)
        ax.legend(fontsize=8)
    n = sorted({g["episodes"] for g in groups})
    fig.suptitle(f"closed-loop outcomes ({'/'.join(map(str, n))} episodes per bar)")
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
