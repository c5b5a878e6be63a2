"""Flight recordings (MCAP; depth as CDR sensor_msgs/Image, the rest JSON-schema). The writer
process (`recording.process`) is not imported here: its child runs it with `python -m`."""
from .reader import Message, RecordingError, RecordingReader, decode_depth, decode_pose
from .writer import Recorder

__all__ = ["Message", "Recorder", "RecordingError", "RecordingReader", "decode_depth",
           "decode_pose"]
