"""Dataset configuration (config/dataset.yaml): radii and the generator's parameters."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from colpred_daemon.config import load_section, read_yaml

from tools.worlds.generators import DATASET_GENERATORS, ClutterParams

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_CONFIG = REPO_ROOT / "config" / "dataset.yaml"
DEFAULT_CAMERA = REPO_ROOT / "config" / "camera.yaml"


@dataclass(frozen=True)
class DatasetConfig:
    drone_radius: float = 0.25  # inflation radius r of the collision image (m)
    safe_radius: float = 0.1  # labels are 0 inside this ball around the camera centre (m)
    generator: str = "clutter"
    clutter: ClutterParams = field(default_factory=ClutterParams)

    def validate(self) -> None:
        if not self.drone_radius > 0:
            raise ValueError(f"drone_radius must be > 0 m, got {self.drone_radius}")
        if not self.safe_radius >= 0:
            raise ValueError(f"safe_radius must be >= 0 m, got {self.safe_radius}")
        if self.generator not in DATASET_GENERATORS:
            raise ValueError(f"unknown generator {self.generator!r} (known: {', '.join(DATASET_GENERATORS)})")

    def generator_params(self):
        return getattr(self, self.generator)


def load_dataset_config(path: str | Path | None = None, generator: str | None = None) -> DatasetConfig:
    p = Path(path) if path is not None else DEFAULT_CONFIG
    data = read_yaml(p) if (path is not None or p.exists()) else {}
    if generator is not None:
        data = {**data, "generator": generator}
    return load_section(DatasetConfig, data, file=p)
