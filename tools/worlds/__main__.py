"""python -m tools.worlds {make, show}: seeded worlds as scene files, and a look at them.

    python -m tools.worlds make corridor --seed 1 --out corridor.yaml
    python -m tools.worlds show corridor.yaml --out corridor.png

``make`` writes the benchmark world of :mod:`tools.worlds.scenarios`: the same scene (seed handling
included) that ``python -m tools.sim --scenario NAME --seed S`` flies. ``show`` draws a top view
(obstacles, start, goal) and the depth / collision images seen from the start pose (camera config
extrinsics). Bad input: one line ``error: ...``, exit code 2.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from colpred_daemon.config import CameraConfig, ConfigError, load_file

from .scenarios import SCENARIOS as NAMES, make_world


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:
        print(f"error: {message}", file=sys.stderr)
        raise SystemExit(2)


def _parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="python -m tools.worlds", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True, parser_class=_Parser)
    m = sub.add_parser("make", help="write a generated world as a scene file")
    m.add_argument("name", help=f"one of {', '.join(NAMES)}")
    m.add_argument("--seed", type=int, default=0)
    m.add_argument("--out", type=Path, required=True)
    s = sub.add_parser("show", help="PNG: top view and the camera's view from the start pose")
    s.add_argument("scene", type=Path)
    s.add_argument("--out", type=Path, required=True)
    s.add_argument("--camera", type=Path, default=None, help="camera config (default config/camera.yaml)")
    s.add_argument("--radius", type=float, default=0.25, help="inflation radius of the collision image (m)")
    return ap


def _make(a: argparse.Namespace) -> int:
    scene = make_world(a.name, a.seed)  # ValueError "unknown world ..." on a bad name
    try:
        scene.save(a.out)
    except OSError as e:
        raise ValueError(f"{a.out}: cannot write scene file ({e.strerror or e})") from None
    print(f"{a.out}: {a.name} (seed {a.seed}), {len(scene.obstacles)} obstacles")
    return 0


def _show(a: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Polygon

    from colpred_daemon.geometry import Pose

    from .render import DepthRenderer
    from .scene import Box, Cylinder, Scene, Sphere, Wall

    if not a.radius >= 0:
        raise ValueError(f"--radius must be >= 0, got {a.radius}")
    scene = Scene.load(a.scene)
    cam_cfg = load_file(CameraConfig, a.camera) if a.camera else CameraConfig()
    camera = cam_cfg.model()
    fig = plt.figure(figsize=(12, 6), constrained_layout=True)
    gs = fig.add_gridspec(2, 2, width_ratios=[1.1, 1])
    top = fig.add_subplot(gs[:, 0])
    for o in scene.obstacles:
        box = o.as_box() if isinstance(o, Wall) else o
        if isinstance(box, Box):
            corners = np.array([[sx, sy, 0] for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]) * box.half_extents
            pts = Pose(box.center, box.quat).transform(corners)
            top.add_patch(Polygon(pts[:, :2], closed=True, color="0.2"))
        elif isinstance(o, Sphere) or (isinstance(o, Cylinder) and abs(o.axis_vector[2]) > 0.99):
            top.add_patch(Circle(o.center[:2], o.radius, color="0.2"))
        elif isinstance(o, Cylinder):  # horizontal/tilted: footprint of the axis segment
            e = o.center + np.outer([-1, 1], o.axis_vector * o.half_length)
            top.plot(e[:, 0], e[:, 1], color="0.2", lw=2)
    if scene.start is not None:
        top.plot(*scene.start.p[:2], "o", color="tab:orange", ms=10, label="start")
        fwd = scene.start.rot @ [1.0, 0, 0]
        top.arrow(*scene.start.p[:2], *(fwd[:2] * 0.8), width=0.05, color="tab:orange")
    if scene.goal is not None:
        top.plot(*np.asarray(scene.goal)[:2], "*", color="tab:orange", ms=16, label="goal")
    top.set_aspect("equal")
    top.autoscale_view()
    top.set_xlabel("x (m)")
    top.set_ylabel("y (m)")
    top.set_title(f"{a.scene.name}: top view ({len(scene.obstacles)} obstacles)")
    top.legend(loc="best")
    if scene.start is not None:
        pose = cam_cfg.mount().camera_pose(scene.start)
        depth, coll = DepthRenderer(camera).render_pair(scene, pose, a.radius)
        cmap = matplotlib.colormaps["turbo_r"].with_extremes(over="white")
        for k, (img, what) in enumerate(((depth, "raw depth"), (coll, f"collision image (r = {a.radius} m)"))):
            ax = fig.add_subplot(gs[k, 1])
            shown = np.where(img >= 1.0 - 1e-6, np.inf, img * camera.d_max)
            im = ax.imshow(shown, cmap=cmap, vmin=0, vmax=camera.d_max * (1 - 1e-4))
            ax.set_title(f"{what} from the start pose")
            ax.set_xticks([])
            ax.set_yticks([])
            fig.colorbar(im, ax=ax, extend="max", label="depth (m), white = none")
    try:
        fig.savefig(a.out, dpi=100)
    except OSError as e:
        raise ValueError(f"{a.out}: cannot write PNG ({e.strerror or e})") from None
    finally:
        plt.close(fig)
    print(f"{a.out}: written")
    return 0


def main(argv: list[str] | None = None) -> int:
    a = _parser().parse_args(argv)
    try:
        return {"make": _make, "show": _show}[a.cmd](a)
    except (ConfigError, ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
