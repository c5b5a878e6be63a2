"""python -m tools.evaluate --model DIR --data H5 [--json metrics.json] [--plots out/] [--card]"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from colpred_daemon.perception.model_file import CARD

from .evaluate import EvalConfig, evaluate, format_table


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.evaluate", description="Table I metrics of a model, P1 and P2.")
    p.add_argument("--model", required=True, help="model directory")
    p.add_argument("--data", required=True, help="test HDF5 (never used in training), or a flight "
                   "recording (.mcap): evaluated against image-based labels (Table I, real images)")
    p.add_argument("--dataset-out", default=None, help="with a recording: keep the dataset made from it here")
    p.add_argument("--json", dest="json_path", default=None, help="write the metrics here")
    p.add_argument("--plots", default=None, help="write slice figures (PNG) into this folder")
    p.add_argument("--points-per-image", type=int, default=4096)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-images", type=int, default=None)
    p.add_argument("--n-plots", type=int, default=4)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--card", action="store_true", help=f"(re)write MODEL/{CARD} with these metrics")
    args = p.parse_args(argv)
    cfg = EvalConfig(
        model=args.model,
        data=args.data,
        json_path=args.json_path,
        plots=args.plots,
        points_per_image=args.points_per_image,
        batch=args.batch,
        seed=args.seed,
        max_images=args.max_images,
        n_plots=args.n_plots,
        threads=args.threads,
    )
    try:
        if str(args.data).endswith(".mcap"):
            import dataclasses
            import tempfile

            tmp = tempfile.TemporaryDirectory(prefix="colpred-eval-")
            out = Path(args.dataset_out) if args.dataset_out else Path(tmp.name) / "recording.h5"
            _dataset_from_recording(Path(args.data), out)
            cfg = dataclasses.replace(cfg, data=str(out))
        result = evaluate(cfg)
        print(format_table(result))
        if args.card:
            from .card import render_card

            cmd = "python -m tools.evaluate " + " ".join(sys.argv[1:] if argv is None else argv)
            (Path(args.model) / CARD).write_text(render_card(Path(args.model), result, cmd))
    except (ValueError, OSError) as e:
        print(f"error: {str(e).splitlines()[0] if str(e) else type(e).__name__}", file=sys.stderr)
        return 2
    return 0


def _dataset_from_recording(rec: Path, out: Path) -> None:
    from colpred_daemon.config import CameraConfig, load_file
    from tools.dataset.config import DEFAULT_CAMERA, load_dataset_config
    from tools.dataset.from_recording import from_recording

    dcfg = load_dataset_config(None)
    cam = load_file(CameraConfig, DEFAULT_CAMERA) if DEFAULT_CAMERA.exists() else CameraConfig()
    res = from_recording(rec, out, cam.model(), cam.mount(), dcfg.drone_radius, dcfg.safe_radius,
                         force=True)
    print(f"{rec}: {res['n_images']} frames labelled from the filled depth images -> {out}",
          file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
