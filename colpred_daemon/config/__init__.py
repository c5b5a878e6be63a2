"""YAML configuration: typed schemas validated on load."""
from .camera import CameraConfig
from .loader import ConfigError, load_file, load_section, read_yaml, to_plain

__all__ = ["CameraConfig", "ConfigError", "load_file", "load_section", "read_yaml", "to_plain"]
