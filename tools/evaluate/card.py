"""MODEL_CARD.md from model.json (training summary) and an evaluation result."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from .evaluate import format_table


def render_card(model_dir: Path, result: dict[str, Any], eval_command: str, notes: str = "") -> str:
    meta = json.loads((Path(model_dir) / "model.json").read_text())
    tr = meta.get("training", {})
    cfg = tr.get("config", {})
    arch = meta["arch"]
    cam = meta["camera"]
    size_kb = sum(p.stat().st_size for p in Path(model_dir).iterdir() if p.is_file() and p.suffix in (".pt", ".onnx")) / 1024
    epochs = tr.get("epochs_done")
    lines = [
        f"# Model card: {Path(model_dir).name}",
        "",
        "Deep collision predictor of the paper (Sec. III): ResNet-8 variational encoder of the normalized",
        "depth image to z (mu at inference) + coordinate FC head g(a, z) -> collision logit.",
        "",
        "## Architecture",
        f"- input: {'full resolution' if arch.get('input_pool', 1) == 1 else str(arch['input_pool']) + 'x' + str(arch['input_pool']) + ' min-pooling of the depth image (keeps the nearest depth of each block)'}",
        f"- encoder: 5x5/2 conv {arch['stem_channels']}, 3x3/2 max-pool, residual blocks {arch['channels']} (BN, ReLU, "
        f"dropout {arch['dropout']}), global average pooling, FC -> mu, log sigma^2 (n_z = {arch['n_z']})",
        f"- head: lift FC 3 -> {arch['n_lift']} (tanh), concat z, tanh hidden {arch['hidden']}, 1 logit",
        f"- camera: {cam['width']}x{cam['height']}, alpha_h {cam['alpha_h']}, alpha_v {cam['alpha_v']}, d_max {cam['d_max']} m; "
        f"drone radius {meta.get('drone_radius')} m (label inflation), safe ball {meta.get('safe_radius')} m",
        f"- files: weights.pt + encoder.onnx, {size_kb:.0f} KiB in all",
        "",
        "## Data",
        f"- training file: `{tr.get('data')}` {json.dumps(tr.get('data_meta', {}))}",
        f"- {tr.get('train_images')} training images; validation: {tr.get('val_source')} ({tr.get('val_images')} images)",
        f"- test: `{result['data']}` {json.dumps(result.get('data_meta', {}))}, {result['n_images']} images never used in training",
        "",
        "## Training",
        f"- {epochs} epochs, {tr.get('steps')} steps, {tr.get('train_seconds')} s of training time on {tr.get('hardware')}",
        f"- points/image {cfg.get('points_per_image')}, batch {cfg.get('batch')}, Adam lr {cfg.get('lr')} (cosine to "
        f"{cfg.get('lr_final_fraction')}x), lambda0 {cfg.get('lambda0')}, lambda1 {cfg.get('lambda1')}, beta {cfg.get('beta')}, "
        f"seed {cfg.get('seed')}, augmentation {cfg.get('augment')}, time budget {cfg.get('time_budget_min')} min",
        "- commands:",
        *[f"  - `{c}`" for c in tr.get("commands", [])],
        "",
        "## Evaluation (per image at threshold 0.5, mean and std over images)",
        f"`{eval_command}`",
        "",
        "```",
        format_table(result),
        "```",
        "",
        f"P1 meets the paper's Table I (acc >= 93.1, prec >= 86.0, rec >= 98.6): **{result['meets_paper_P1']}**.",
        f"ONNX encoder vs torch, max |dz| on one image: {result.get('onnx_vs_torch_max_abs_z')}.",
    ]
    if tr.get("last_val"):
        v = tr["last_val"]
        lines += ["", f"Last validation (P1 points, split of training file): acc {100 * v['accuracy']:.2f} %, "
                  f"prec {100 * v['precision']:.2f} %, rec {100 * v['recall']:.2f} %."]
    if notes:
        lines += ["", "## Notes", notes]
    return "\n".join(lines) + "\n"
