"""python -m tools.train --data data/train.h5 --out models/my_model --epochs N [options]"""
from __future__ import annotations

import argparse
import sys

from colpred_daemon.perception.network import NetworkConfig

from .trainer import TrainConfig, train


def parse(argv: list[str] | None) -> TrainConfig:
    p = argparse.ArgumentParser(prog="python -m tools.train", description="Train the deep collision predictor.")
    p.add_argument("--data", required=True, help="training HDF5 (tools.dataset layout)")
    p.add_argument("--out", required=True, help="output model directory (also holds checkpoint.pt)")
    p.add_argument("--epochs", type=int, default=20)
    p.add_argument("--val", default=None, help="separate validation HDF5 (default: last images of --data)")
    p.add_argument("--points-per-image", type=int, default=4096)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--time-budget-min", type=float, default=None, help="stop (with a checkpoint) after M minutes")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    p.add_argument("--init-from", default=None, metavar="MODEL_DIR",
                   help="fine-tune: start from this model's weights (fresh optimizer and LR schedule)")
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--lambda0", type=float, default=1.0, help="BCE weight of the free class")
    p.add_argument("--lambda1", type=float, default=2.0, help="BCE weight of the collision class")
    p.add_argument("--beta", type=float, default=1.0, help="KL beta (beta_norm = beta * n_z / (H W))")
    p.add_argument("--val-fraction", type=float, default=0.05)
    p.add_argument("--max-val-images", type=int, default=300)
    p.add_argument("--max-images", type=int, default=None, help="use only the first N images of --data")
    p.add_argument("--workers", type=int, default=1, help="DataLoader worker processes")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    p.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"))
    p.add_argument("--no-augment", action="store_true")
    p.add_argument("--reset-logvar", action="store_true", help="with --resume: re-initialize the log sigma^2 layer")
    p.add_argument("--n-z", type=int, default=128)
    p.add_argument("--n-lift", type=int, default=32)
    p.add_argument("--hidden", type=int, nargs="+", default=[64, 64, 64], help="head hidden widths (<= 128)")
    p.add_argument("--dropout", type=float, default=0.1)
    p.add_argument("--input-pool", type=int, default=1, help="k x k min-pool of the input depth (1 = full resolution)")
    a = p.parse_args(argv)
    return TrainConfig(
        data=a.data,
        out=a.out,
        epochs=a.epochs,
        val=a.val,
        points_per_image=a.points_per_image,
        batch=a.batch,
        seed=a.seed,
        time_budget_min=a.time_budget_min,
        resume=a.resume,
        lr=a.lr,
        lambda0=a.lambda0,
        lambda1=a.lambda1,
        beta=a.beta,
        val_fraction=a.val_fraction,
        max_val_images=a.max_val_images,
        max_images=a.max_images,
        workers=a.workers,
        threads=a.threads,
        device=a.device,
        augment=not a.no_augment,
        reset_logvar=a.reset_logvar,
        init_from=a.init_from,
        net=NetworkConfig(n_z=a.n_z, n_lift=a.n_lift, hidden=tuple(a.hidden), dropout=a.dropout, input_pool=a.input_pool),
    )


def main(argv: list[str] | None = None) -> int:
    try:
        cfg = parse(argv)
        argv_used = sys.argv[1:] if argv is None else list(argv)
        summary = train(cfg, log=lambda m: print(m, flush=True), command="python -m tools.train " + " ".join(argv_used))
    except (ValueError, OSError) as e:
        print(f"error: {str(e).splitlines()[0] if str(e) else type(e).__name__}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted; the last finished epoch is checkpointed (use --resume)", file=sys.stderr)
        return 130
    last = summary.get("last_val") or {}
    if last:
        print(
            f"done: {summary['epochs_done']} epochs, {summary['train_seconds']:.0f} s; val acc {100 * last['accuracy']:.2f} "
            f"prec {100 * last['precision']:.2f} rec {100 * last['recall']:.2f} -> {cfg.out}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
