"""PNG grid of a dataset's images: raw depth next to the collision image, in metres."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from . import h5io


def write_preview(path: str | Path, out: str | Path, count: int = 6, start: int = 0) -> int:
    """Write ``count`` done image pairs from index ``start`` on; returns how many were drawn."""
    if count < 1:
        raise ValueError(f"--count must be >= 1, got {count}")
    if start < 0:
        raise ValueError(f"--start must be >= 0, got {start}")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = Path(path)
    with h5io.open_read(p) as f:
        meta = h5io.read_meta(f, p)
        d_max = float(meta["camera"]["d_max"])
        done = np.nonzero(np.asarray(f["done"][:], dtype=bool))[0]
        idx = [int(i) for i in done[done >= start][:count]]
        if not idx:
            raise ValueError(f"{p}: no finished images from index {start} on")
        pairs = [(i, h5io.from_uint16(f["depth"][i]) * d_max, h5io.from_uint16(f["collision"][i]) * d_max,
                  np.asarray(f["pose"][i])) for i in idx]
    cmap = matplotlib.colormaps["turbo_r"].with_extremes(over="white")  # white = no return
    n = len(pairs)
    h, w = pairs[0][1].shape
    fig, axes = plt.subplots(n, 2, figsize=(2 * 4.2, n * 4.2 * h / w + 1.4), squeeze=False,
                             constrained_layout=True)
    im = None
    for row, (i, depth, coll, pose) in enumerate(pairs):
        for col, (img, what) in enumerate(((depth, "raw depth"), (coll, f"collision (r = {meta['drone_radius']} m)"))):
            ax = axes[row, col]
            shown = np.where(img >= d_max * (1 - 1e-6), np.inf, img)
            im = ax.imshow(shown, cmap=cmap, vmin=0.0, vmax=d_max * (1 - 1e-4), interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"#{i} {what}, min {img.min():.2f} m", fontsize=8)
        axes[row, 0].set_ylabel(f"p = ({pose[0]:.1f}, {pose[1]:.1f}, {pose[2]:.1f})", fontsize=7)
    cb = fig.colorbar(im, ax=axes, location="bottom", shrink=0.8, extend="max", aspect=40)
    cb.set_label(f"depth along the optical axis (m); white = no return within {d_max:g} m")
    gen = meta["generator"]["name"]
    fig.suptitle(f"{p.name}: {gen}, seed {meta['seed']}, {meta['n_images']} images", fontsize=10)
    try:
        fig.savefig(out, dpi=110)
    except OSError as e:
        raise ValueError(f"{out}: cannot write PNG ({e.strerror or e})") from None
    finally:
        plt.close(fig)
    return n
