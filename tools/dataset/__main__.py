"""python -m tools.dataset {generate, info, preview}: the training dataset of depth/collision images.

    python -m tools.dataset generate --out data/train.h5 --images 10000 --seed 1 --workers 2
    python -m tools.dataset info data/train.h5 [--json]
    python -m tools.dataset generate ... --shard 0/2   (other machine: --shard 1/2), then
    python -m tools.dataset merge a.h5 b.h5 --out data/train.h5
    python -m tools.dataset generate ... --cluster ray://head:10001   (Ray; docs/cluster.md)
    python -m tools.dataset concat data/train.h5 data/open.h5 --out data/mix.h5
    python -m tools.dataset preview data/train.h5 --out preview.png
    python -m tools.dataset from-recording REC.mcap --out data/real.h5   (image-based labels)
    python -m tools.dataset relabel data/test.h5 --out data/test_img.h5  (same, on synthetic depth)
    python -m tools.dataset agreement data/test.h5 data/test_img.h5      (exact vs image labels)

Bad input (unknown generator, negative counts, unwritable path, corrupt or foreign file, invalid
config, an unreachable or incompatible Ray cluster) prints one line ``error: ...`` and exits with
code 2.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from colpred_daemon.config import CameraConfig, ConfigError, load_file
from tools.cluster.cli import add_cluster_argument, workers_help


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2 (argparse's own convention too)
        print(f"error: {message}", file=sys.stderr)
        raise SystemExit(2)


def _parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="python -m tools.dataset", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True, parser_class=_Parser)
    g = sub.add_parser("generate", help="render a dataset (resumes an interrupted run)")
    g.add_argument("--out", type=Path, required=True, help="output HDF5 file")
    g.add_argument("--images", type=int, required=True, help="number of image pairs")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--workers", type=int, default=None, help=workers_help())
    add_cluster_argument(g, "the same file bytes")
    g.add_argument("--config", type=Path, default=None, help="dataset config (default config/dataset.yaml)")
    g.add_argument("--camera", type=Path, default=None, help="camera config (default config/camera.yaml)")
    g.add_argument("--generator", default=None, help="override the config's generator (e.g. clutter)")
    g.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto",
                   help="warp device for rendering (auto = CUDA if present; bytes are reproducible per device type)")
    g.add_argument("--shard", default="0/1", metavar="K/N",
                   help="render only images i with i mod N == K (other machines do the rest; see merge)")
    g.add_argument("--force", action="store_true", help="overwrite an existing file made with other parameters")
    g.add_argument("--json", action="store_true", help="print figures as JSON on stdout")
    g.add_argument("--no-progress", action="store_true")
    i = sub.add_parser("info", help="metadata and completion of a dataset file")
    i.add_argument("path", type=Path)
    i.add_argument("--json", action="store_true")
    mg = sub.add_parser("merge", help="combine shard files of one dataset into one file")
    mg.add_argument("inputs", type=Path, nargs="+")
    mg.add_argument("--out", type=Path, required=True)
    mg.add_argument("--force", action="store_true")
    mg.add_argument("--json", action="store_true")
    cc = sub.add_parser("concat", help="join different datasets (same camera and radii) into one training file")
    cc.add_argument("inputs", type=Path, nargs="+")
    cc.add_argument("--out", type=Path, required=True)
    cc.add_argument("--force", action="store_true")
    cc.add_argument("--json", action="store_true")
    fr = sub.add_parser("from-recording", help="dataset with image-based labels from a flight recording")
    fr.add_argument("recording", type=Path)
    fr.add_argument("--out", type=Path, required=True)
    fr.add_argument("--every", type=int, default=1, help="take every N-th depth frame (default 1)")
    fr.add_argument("--max-frames", type=int, default=None)
    fr.add_argument("--config", type=Path, default=None, help="dataset config for the radii (default config/dataset.yaml)")
    fr.add_argument("--camera", type=Path, default=None, help="camera config (default config/camera.yaml)")
    rl = sub.add_parser("relabel", help="copy of a dataset with image-based collision images")
    rl.add_argument("path", type=Path)
    rl.add_argument("--out", type=Path, required=True)
    rl.add_argument("--max-images", type=int, default=None)
    for sp in (fr, rl):
        sp.add_argument("--force", action="store_true")
        sp.add_argument("--json", action="store_true")
        sp.add_argument("--no-progress", action="store_true")
    ag = sub.add_parser("agreement", help="image-based vs exact labels per depth band")
    ag.add_argument("exact", type=Path)
    ag.add_argument("image", type=Path)
    ag.add_argument("--points", type=int, default=4096)
    ag.add_argument("--seed", type=int, default=0)
    ag.add_argument("--json", action="store_true")
    p = sub.add_parser("preview", help="PNG grid of depth and collision images")
    p.add_argument("path", type=Path)
    p.add_argument("--out", type=Path, required=True, help="PNG file to write")
    p.add_argument("--count", type=int, default=6, help="number of image pairs (default 6)")
    p.add_argument("--start", type=int, default=0, help="first image index")
    return ap


def _camera(path: Path | None):
    from .config import DEFAULT_CAMERA

    p = path if path is not None else DEFAULT_CAMERA
    if path is None and not p.exists():
        return CameraConfig().model()
    return load_file(CameraConfig, p).model()


def _cmd_generate(a: argparse.Namespace) -> int:
    from .config import load_dataset_config
    from .generate import generate

    try:
        k, n = (int(v) for v in a.shard.split("/"))
    except ValueError:
        raise ValueError(f"--shard must be K/N (e.g. 0/2), got {a.shard!r}") from None
    cfg = load_dataset_config(a.config, a.generator)
    res = generate(a.out, a.images, a.seed, cfg, _camera(a.camera), workers=a.workers,
                   force=a.force, progress=not a.no_progress,
                   device=None if a.device == "auto" else ("cuda:0" if a.device == "cuda" else "cpu"),
                   shard=(k, n), cluster=a.cluster)
    if a.json:
        print(json.dumps(res, sort_keys=True))
    else:
        if res["complete"]:
            state = "complete"
        elif res["interrupted"]:
            state = "interrupted; rerun the same command to resume"
        elif res["shard_complete"]:
            state = f"shard {res['shard']} complete; merge the shard files"
        else:
            state = "incomplete"
        print(f"{res['path']}: {res['n_done']}/{res['n_images']} images ({state}); "
              f"generated {res['generated']} in {res['seconds']:.1f} s = {res['pairs_per_s']:.1f} pairs/s")
    return 130 if res["interrupted"] else 0


def _cmd_merge(a: argparse.Namespace) -> int:
    from .generate import merge

    res = merge(a.out, a.inputs, force=a.force)
    if a.json:
        print(json.dumps(res, sort_keys=True))
    else:
        print(f"{res['path']}: {res['n_done']}/{res['n_images']} images from {len(a.inputs)} files"
              f"{'' if res['complete'] else ' (incomplete)'}")
    return 0


def _cmd_concat(a: argparse.Namespace) -> int:
    from .generate import concat

    res = concat(a.out, a.inputs, force=a.force)
    if a.json:
        print(json.dumps(res, sort_keys=True))
    else:
        print(f"{res['path']}: {res['n_images']} images from {len(a.inputs)} datasets")
    return 0


def _cmd_info(a: argparse.Namespace) -> int:
    from .h5io import summary

    s = summary(a.path)
    if a.json:
        print(json.dumps(s, sort_keys=True))
        return 0
    m = s["meta"]
    cam = m["camera"]
    gen = m["generator"]
    print(f"{s['path']}: {s['n_done']}/{s['n_images']} images done ({'complete' if s['complete'] else 'incomplete'}), "
          f"{s['file_size_bytes'] / 1e6:.1f} MB")
    print(f"  camera   {cam['width']}x{cam['height']}, alpha_h {cam['alpha_h']}, alpha_v {cam['alpha_v']}, d_max {cam['d_max']} m")
    print(f"  radii    drone {m['drone_radius']} m (collision image), safe ball {m['safe_radius']} m")
    print(f"  generator {gen['name']} seed {m['seed']}  code {m.get('code_version', '?')}")
    print(f"  params   {json.dumps(gen['params'], sort_keys=True)}")
    return 0


def _cmd_from_recording(a: argparse.Namespace) -> int:
    from colpred_daemon.config import CameraConfig

    from .config import DEFAULT_CAMERA, load_dataset_config
    from .from_recording import from_recording

    cfg = load_dataset_config(a.config)
    p = a.camera if a.camera is not None else DEFAULT_CAMERA
    cam_cfg = load_file(CameraConfig, p) if (a.camera is not None or p.exists()) else CameraConfig()
    res = from_recording(a.recording, a.out, cam_cfg.model(), cam_cfg.mount(), cfg.drone_radius,
                         cfg.safe_radius, every=a.every, max_frames=a.max_frames, force=a.force,
                         progress=not a.no_progress)
    print(json.dumps(res, sort_keys=True) if a.json else
          f"{res['path']}: {res['n_images']} images from {res['recording']} ({res['with_pose']} with a pose), "
          f"image-based labels; {res['images_per_s']:.1f} images/s (labelling {res['label_images_per_s']:.1f} images/s)")
    return 0


def _cmd_relabel(a: argparse.Namespace) -> int:
    from .from_recording import relabel

    res = relabel(a.path, a.out, max_images=a.max_images, force=a.force, progress=not a.no_progress)
    print(json.dumps(res, sort_keys=True) if a.json else
          f"{res['path']}: {res['n_images']} images of {res['source']} relabelled from depth alone; "
          f"labelling {res['label_images_per_s']:.1f} images/s")
    return 0


def _cmd_agreement(a: argparse.Namespace) -> int:
    from .agreement import format_agreement, label_agreement

    res = label_agreement(a.exact, a.image, a.points, a.seed)
    print(json.dumps(res, sort_keys=True) if a.json else
          f"{res['n_images']} images, {res['points_per_image']} frustum points each, seed {res['seed']}\n"
          + format_agreement(res))
    return 0


def _cmd_preview(a: argparse.Namespace) -> int:
    from .preview import write_preview

    n = write_preview(a.path, a.out, a.count, a.start)
    print(f"{a.out}: {n} image pairs")
    return 0


def main(argv: list[str] | None = None) -> int:
    a = _parser().parse_args(argv)
    try:
        return {"generate": _cmd_generate, "info": _cmd_info, "merge": _cmd_merge, "concat": _cmd_concat,
                "preview": _cmd_preview, "from-recording": _cmd_from_recording,
                "relabel": _cmd_relabel, "agreement": _cmd_agreement}[a.cmd](a)
    except (ConfigError, ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
