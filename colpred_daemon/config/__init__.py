"""YAML configuration: typed schemas validated on load."""
from .camera import CameraConfig
from .loader import (ConfigError, load_file, load_layered, load_section, merge_sections, read_yaml,
                     read_yaml_layers, to_plain)

__all__ = ["CameraConfig", "ConfigError", "load_file", "load_layered", "load_section", "merge_sections",
           "read_yaml", "read_yaml_layers", "to_plain"]
