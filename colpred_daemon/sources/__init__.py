"""Depth and pose sources: realsense (lazy pyrealsense2), replay of a recording, mock camera."""
from .base import DepthFrame, DepthSource, Intrinsics, PoseSource, SourceError

__all__ = ["DepthFrame", "DepthSource", "Intrinsics", "PoseSource", "SourceError"]
