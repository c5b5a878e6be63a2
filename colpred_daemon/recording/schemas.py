"""MCAP channel topics and JSON schemas (viewable in Foxglove).

Depth and poses use Foxglove's well-known schemas (``foxglove.RawImage`` with ``16UC1`` depth in
millimetres, ``foxglove.PoseInFrame``, ``foxglove.CameraCalibration``) so Foxglove Studio shows them
as an image and a 3-D pose; daemon internals use small ``colpred.*`` JSON schemas.
"""
from __future__ import annotations

import json

TOPIC_DEPTH = "/camera/depth"
TOPIC_CAMERA_INFO = "/camera/info"
TOPIC_POSE = "/vehicle/pose"
TOPIC_LATENT = "/perception/latent"
TOPIC_SETPOINT = "/control/setpoint"
TOPIC_STATUS = "/control/status"
TOPIC_EVENT = "/events"

# Depth messages end with this key and the base64 image (lets readers skip JSON-scanning it).
DATA_KEY = b', "data": "'
DEPTH_UNIT_M = 0.001  # 16UC1 depth: 1 count = 1 mm, 0 = no data (RealSense z16 convention)

_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}


def _obj(props: dict, title: str) -> dict:
    return {"title": title, "type": "object", "properties": props}


SCHEMAS: dict[str, dict] = {
    "foxglove.RawImage": _obj({
        "timestamp": _TIME, "frame_id": {"type": "string"},
        "width": {"type": "integer"}, "height": {"type": "integer"},
        "encoding": {"type": "string"}, "step": {"type": "integer"},
        "data": {"type": "string", "contentEncoding": "base64"},
        "seq": {"type": "integer"},
    }, "foxglove.RawImage"),
    "foxglove.CameraCalibration": _obj({
        "timestamp": _TIME, "frame_id": {"type": "string"},
        "width": {"type": "integer"}, "height": {"type": "integer"},
        "distortion_model": {"type": "string"},
        "D": {"type": "array", "items": {"type": "number"}},
        "K": {"type": "array", "items": {"type": "number"}},
        "R": {"type": "array", "items": {"type": "number"}},
        "P": {"type": "array", "items": {"type": "number"}},
    }, "foxglove.CameraCalibration"),
    "foxglove.PoseInFrame": _obj({
        "timestamp": _TIME, "frame_id": {"type": "string"},
        "pose": {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}},
        "velocity": {"type": "array", "items": {"type": "number"}},
    }, "foxglove.PoseInFrame"),
    "colpred.Latent": _obj({
        "timestamp": _TIME, "frame_seq": {"type": "integer"},
        "z": {"type": "array", "items": {"type": "number"}},
        "fill_ms": {"type": "number"}, "encode_ms": {"type": "number"},
    }, "colpred.Latent"),
    "colpred.Setpoint": _obj({
        "timestamp": _TIME,
        "forward": {"type": "number"}, "right": {"type": "number"}, "down": {"type": "number"},
        "yaw_rate": {"type": "number"}, "motion": {"type": "boolean"},
        "reason": {"type": "string"},
    }, "colpred.Setpoint"),
    "colpred.ControlStatus": _obj({
        "timestamp": _TIME, "status": {"type": "string"}, "ok": {"type": "boolean"},
        "solve_ms": {"type": "number"}, "period_ms": {"type": "number"},
        "late_ms": {"type": "number"}, "latent_seq": {"type": "integer"},
        "frame_latency_ms": {"type": ["number", "null"]}, "state": {"type": "string"},
        "trigger": {"type": "string"},
        "scores": {"type": "array", "items": {"type": "number"}},
    }, "colpred.ControlStatus"),
    "colpred.Event": _obj({
        "timestamp": _TIME, "kind": {"type": "string"}, "detail": {"type": "string"},
    }, "colpred.Event"),
}

TOPIC_SCHEMA = {
    TOPIC_DEPTH: "foxglove.RawImage",
    TOPIC_CAMERA_INFO: "foxglove.CameraCalibration",
    TOPIC_POSE: "foxglove.PoseInFrame",
    TOPIC_LATENT: "colpred.Latent",
    TOPIC_SETPOINT: "colpred.Setpoint",
    TOPIC_STATUS: "colpred.ControlStatus",
    TOPIC_EVENT: "colpred.Event",
}


def schema_bytes(name: str) -> bytes:
    return json.dumps(SCHEMAS[name]).encode()


def time_msg(t: float) -> dict[str, int]:
    ns = int(round(t * 1e9))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def time_from_msg(m: dict) -> float:
    return m["sec"] + m["nsec"] * 1e-9
