"""How image-based labels agree with the exact ones, per depth band, on one synthetic dataset and
its relabelled copy (``relabel``): the same images and the same query points, two collision images.

Points are uniform in the frustum (the evaluation's P2 points; the out-of-view points of P1 get
label 1 under both rules). A band is the point's depth z_C. "missed" counts points the exact
labels call collision and the image-based ones free (obstacles hidden or outside the view, which
the image cannot inflate), "extra" the reverse.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from colpred_daemon.geometry import CameraModel

from . import h5io
from .labels import label_points, sample_frustum_points

BANDS_M = (0.0, 1.0, 2.0, 3.0, 4.0, 5.0)


def label_agreement(exact: Path, image: Path, points: int = 4096, seed: int = 0,
                    batch: int = 16) -> dict[str, Any]:
    with h5io.open_read(exact) as fe, h5io.open_read(image) as fi:
        me, mi = h5io.read_meta(fe, Path(exact)), h5io.read_meta(fi, Path(image))
        camera = CameraModel.from_dict(me["camera"])
        safe = float(me["safe_radius"])
        n = min(int(np.asarray(fe["done"][:]).sum()), int(np.asarray(fi["done"][:]).sum()))
        if n == 0:
            raise ValueError(f"{image}: no finished images")
        if not np.array_equal(fe["depth"][0], fi["depth"][0]):
            raise ValueError(f"{image}: depth images differ from {exact}'s; not a relabelled copy")
        bands = np.asarray(BANDS_M) * camera.d_max / 5.0
        tot = np.zeros((len(bands) - 1, 4), np.int64)  # n, agree, missed, extra
        for b0 in range(0, n, batch):
            idx = list(range(b0, min(n, b0 + batch)))
            ce = h5io.from_uint16(fe["collision"][idx])
            ci = h5io.from_uint16(fi["collision"][idx])
            a = sample_frustum_points(np.random.default_rng([seed, b0]), len(idx), points, camera)
            ye = label_points(ce, a, camera, safe).astype(bool)
            yi = label_points(ci, a, camera, safe).astype(bool)
            band = np.digitize(a[..., 2] * camera.d_max, bands[1:-1])
            for k in range(len(bands) - 1):
                m = band == k
                tot[k] += [m.sum(), (ye == yi)[m].sum(), (ye & ~yi)[m].sum(), (~ye & yi)[m].sum()]
    rows = []
    for k in range(len(bands) - 1):
        cnt, agree, missed, extra = (int(v) for v in tot[k])
        rows.append({"band_m": [float(bands[k]), float(bands[k + 1])], "points": cnt,
                     "agree": agree / max(cnt, 1), "missed": missed / max(cnt, 1),
                     "extra": extra / max(cnt, 1)})
    allc = tot.sum(0)
    return {"exact": str(exact), "image": str(image), "n_images": n, "points_per_image": points,
            "seed": seed, "bands": rows, "all": {"agree": float(allc[1] / allc[0]),
                                                "missed": float(allc[2] / allc[0]),
                                                "extra": float(allc[3] / allc[0])},
            "image_label_params": mi.get("generator", {}).get("params", {})}


def format_agreement(r: dict[str, Any]) -> str:
    lines = ["| depth band (m) | points | agree | missed (exact 1, image 0) | extra (exact 0, image 1) |",
             "|---|---|---|---|---|"]
    for b in r["bands"]:
        lines.append(f"| {b['band_m'][0]:.0f}-{b['band_m'][1]:.0f} | {b['points']} | {100 * b['agree']:.1f} % | "
                     f"{100 * b['missed']:.1f} % | {100 * b['extra']:.1f} % |")
    a = r["all"]
    lines.append(f"| all | {sum(b['points'] for b in r['bands'])} | {100 * a['agree']:.1f} % | "
                 f"{100 * a['missed']:.1f} % | {100 * a['extra']:.1f} % |")
    return "\n".join(lines)
