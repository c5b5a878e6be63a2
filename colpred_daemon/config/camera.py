"""The camera section of every config: intrinsics (half-FOVs, resolution, d_max) and mount."""
from __future__ import annotations

from dataclasses import dataclass

from ..geometry import CameraModel, CameraMount


@dataclass(frozen=True)
class CameraConfig:
    """Defaults: the paper's Realsense D455 setting (480x270, alpha_h 0.785, alpha_v 0.442, 5 m)."""

    width: int = 480
    height: int = 270
    alpha_h: float = 0.785
    alpha_v: float = 0.442
    d_max: float = 5.0
    # Extrinsics body -> camera: B_p_C (m, FLU) and a downward pitch of the optical axis (rad).
    mount_position: tuple[float, float, float] = (0.10, 0.0, 0.0)
    mount_pitch: float = 0.0

    def validate(self) -> None:
        self.model()  # CameraModel checks ranges and raises ValueError with the field name

    def model(self) -> CameraModel:
        return CameraModel(self.width, self.height, self.alpha_h, self.alpha_v, self.d_max)

    def mount(self) -> CameraMount:
        return CameraMount(self.mount_position, self.mount_pitch)
