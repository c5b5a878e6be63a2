"""Guidance above the NMPC: sub-goals around what blocks the straight line (see layer.py)."""
from .config import GuidanceConfig
from .field import CollisionField, DepthField, NetworkField
from .layer import ALIGN, DETOUR, DIRECT, EXPLORE, SCAN, Guidance, GuidanceEvent, Reference
from .memory import Memory
from .progress import StallDetector
from .selector import Survey, survey

__all__ = ["ALIGN", "DETOUR", "DIRECT", "EXPLORE", "SCAN", "CollisionField", "DepthField", "Guidance",
           "GuidanceConfig", "GuidanceEvent", "Memory", "NetworkField", "Reference",
           "StallDetector", "Survey", "survey"]
