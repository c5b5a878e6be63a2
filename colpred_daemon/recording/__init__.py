"""Flight recordings (MCAP, JSON-schema channels viewable in Foxglove)."""
from .reader import Message, RecordingError, RecordingReader, decode_depth, decode_pose
from .writer import Recorder

__all__ = ["Message", "Recorder", "RecordingError", "RecordingReader", "decode_depth",
           "decode_pose"]
