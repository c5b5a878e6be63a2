"""Scene model: convex obstacles in the world frame W (ENU, z up), a start pose and a goal.

Obstacle types (all convex, so ray casting and clearance are exact):

* ``Box``: centre, half extents along its local axes, orientation quaternion W_q_box [w,x,y,z].
* ``Cylinder``: centre, radius, half length, axis (``"z"`` vertical pillar/tree, ``"x"``/``"y"``
  horizontal, or any 3-vector); capped (flat ends).
* ``Sphere``: centre, radius.
* ``Wall``: a vertical slab from ``start`` to ``end`` (x, y) between ``z_min`` and ``z_max``, with a
  ``thickness``; it is a Box for rendering and clearance.

Scene file (YAML), every length in metres::

    name: corridor            # optional
    obstacles:
      - {type: box, center: [2, 0, 1], half_extents: [0.3, 0.2, 0.5], quat: [1, 0, 0, 0]}
      - {type: cylinder, center: [3, 1, 1.5], radius: 0.2, half_length: 1.5, axis: z}
      - {type: sphere, center: [4, -1, 1], radius: 0.4}
      - {type: wall, start: [0, 2], end: [10, 2], z_min: 0, z_max: 3, thickness: 0.2}
    start: {position: [0, 0, 1.5], yaw: 0.0}   # body pose W_T_B; or quat: [w, x, y, z]
    goal: [12, 0, 1.5]                          # optional

``Scene.primitives()`` packs everything into arrays (kind, centre, rotation, params) for the
renderer and clearance; the array layout is defined here once.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Union

import numpy as np
import yaml

from colpred_daemon.geometry import Pose, check_unit_quaternion, quat_from_euler, quat_to_rot

# Primitive kinds in packed arrays (renderer kernels and clearance switch on these).
KIND_BOX = 0
KIND_CYLINDER = 1
KIND_SPHERE = 2

_AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


def _vec(value: Any, n: int, what: str) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a list of {n} numbers, got {value!r}") from None
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{what} must be a list of {n} finite numbers, got {value!r}")
    return a


def _pos(value: Any, what: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a number, got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{what} must be a finite number > 0, got {value!r}")
    return v


def _frame_with_z(axis: np.ndarray) -> np.ndarray:
    """A rotation matrix whose third column is the unit vector ``axis``."""
    z = axis / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


@dataclass(frozen=True)
class Box:
    center: np.ndarray
    half_extents: np.ndarray
    quat: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _vec(self.center, 3, "box center"))
        h = _vec(self.half_extents, 3, "box half_extents")
        if np.any(h <= 0):
            raise ValueError(f"box half_extents must be > 0, got {h.tolist()}")
        object.__setattr__(self, "half_extents", h)
        object.__setattr__(self, "quat", check_unit_quaternion(self.quat, "box quat"))

    def packed(self) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
        return KIND_BOX, self.center, quat_to_rot(self.quat), self.half_extents

    def to_dict(self) -> dict[str, Any]:
        return {"type": "box", "center": self.center.tolist(),
                "half_extents": self.half_extents.tolist(), "quat": self.quat.tolist()}


@dataclass(frozen=True)
class Cylinder:
    center: np.ndarray
    radius: float
    half_length: float
    axis: Union[str, np.ndarray] = "z"

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _vec(self.center, 3, "cylinder center"))
        object.__setattr__(self, "radius", _pos(self.radius, "cylinder radius"))
        object.__setattr__(self, "half_length", _pos(self.half_length, "cylinder half_length"))
        if isinstance(self.axis, str):
            if self.axis not in _AXES:
                raise ValueError(f"cylinder axis must be x, y, z or a 3-vector, got {self.axis!r}")
        else:
            a = _vec(self.axis, 3, "cylinder axis")
            n = float(np.linalg.norm(a))
            if n < 1e-9:
                raise ValueError("cylinder axis must be a non-zero vector")
            # Normalize once; an already-unit axis is kept bit for bit (file round trips).
            object.__setattr__(self, "axis", a if abs(n - 1.0) < 1e-12 else a / n)

    @property
    def axis_vector(self) -> np.ndarray:
        return np.array(_AXES[self.axis]) if isinstance(self.axis, str) else self.axis

    def packed(self) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
        rot = _frame_with_z(self.axis_vector)
        return KIND_CYLINDER, self.center, rot, np.array([self.radius, self.half_length, 0.0])

    def to_dict(self) -> dict[str, Any]:
        axis = self.axis if isinstance(self.axis, str) else self.axis.tolist()
        return {"type": "cylinder", "center": self.center.tolist(), "radius": self.radius,
                "half_length": self.half_length, "axis": axis}


@dataclass(frozen=True)
class Sphere:
    center: np.ndarray
    radius: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _vec(self.center, 3, "sphere center"))
        object.__setattr__(self, "radius", _pos(self.radius, "sphere radius"))

    def packed(self) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
        return KIND_SPHERE, self.center, np.eye(3), np.array([self.radius, 0.0, 0.0])

    def to_dict(self) -> dict[str, Any]:
        return {"type": "sphere", "center": self.center.tolist(), "radius": self.radius}


@dataclass(frozen=True)
class Wall:
    """Vertical slab between two (x, y) points; rendered as a Box."""

    start: np.ndarray
    end: np.ndarray
    z_min: float = 0.0
    z_max: float = 3.0
    thickness: float = 0.2

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", _vec(self.start, 2, "wall start"))
        object.__setattr__(self, "end", _vec(self.end, 2, "wall end"))
        if np.linalg.norm(self.end - self.start) < 1e-6:
            raise ValueError("wall start and end must differ")
        object.__setattr__(self, "thickness", _pos(self.thickness, "wall thickness"))
        z0, z1 = float(self.z_min), float(self.z_max)
        if not (math.isfinite(z0) and math.isfinite(z1) and z1 > z0):
            raise ValueError(f"wall needs z_max > z_min, got {z0} .. {z1}")
        object.__setattr__(self, "z_min", z0)
        object.__setattr__(self, "z_max", z1)

    def as_box(self) -> Box:
        d = self.end - self.start
        mid = 0.5 * (self.start + self.end)
        yaw = math.atan2(d[1], d[0])
        return Box(
            center=np.array([mid[0], mid[1], 0.5 * (self.z_min + self.z_max)]),
            half_extents=np.array([0.5 * np.linalg.norm(d), 0.5 * self.thickness,
                                   0.5 * (self.z_max - self.z_min)]),
            quat=quat_from_euler(0.0, 0.0, yaw),
        )

    def packed(self) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
        return self.as_box().packed()

    def to_dict(self) -> dict[str, Any]:
        return {"type": "wall", "start": self.start.tolist(), "end": self.end.tolist(),
                "z_min": self.z_min, "z_max": self.z_max, "thickness": self.thickness}


Obstacle = Union[Box, Cylinder, Sphere, Wall]


@dataclass(frozen=True)
class Primitives:
    """Packed obstacles: kind (M,) int32, center (M,3), rot (M,3,3) W_R_local, params (M,3).

    params: box = half extents; cylinder = (radius, half_length, 0) along local z; sphere = (radius,0,0).
    """

    kind: np.ndarray
    center: np.ndarray
    rot: np.ndarray
    params: np.ndarray

    def __len__(self) -> int:
        return int(self.kind.shape[0])


@dataclass(frozen=True)
class Scene:
    obstacles: tuple[Obstacle, ...] = ()
    start: Pose | None = None
    goal: np.ndarray | None = None
    name: str = ""

    def primitives(self) -> Primitives:
        packed = [o.packed() for o in self.obstacles]
        m = len(packed)
        return Primitives(
            kind=np.array([p[0] for p in packed], dtype=np.int32).reshape(m),
            center=np.array([p[1] for p in packed], dtype=float).reshape(m, 3),
            rot=np.array([p[2] for p in packed], dtype=float).reshape(m, 3, 3),
            params=np.array([p[3] for p in packed], dtype=float).reshape(m, 3),
        )

    # -- YAML ------------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {}
        if self.name:
            d["name"] = self.name
        d["obstacles"] = [o.to_dict() for o in self.obstacles]
        if self.start is not None:
            d["start"] = {"position": self.start.p.tolist(), "quat": self.start.q.tolist()}
        if self.goal is not None:
            d["goal"] = np.asarray(self.goal).tolist()
        return d

    def save(self, path: str | Path) -> None:
        Path(path).write_text(yaml.safe_dump(self.to_dict(), sort_keys=False))

    @staticmethod
    def from_dict(d: Any) -> "Scene":
        if not isinstance(d, dict):
            raise ValueError(f"scene must be a mapping, got {type(d).__name__}")
        unknown = set(d) - {"name", "obstacles", "start", "goal"}
        if unknown:
            raise ValueError(f"unknown scene key(s): {', '.join(sorted(unknown))}")
        obs_in = d.get("obstacles") or []
        if not isinstance(obs_in, list):
            raise ValueError("scene obstacles must be a list")
        obstacles = tuple(_obstacle_from_dict(o, i) for i, o in enumerate(obs_in))
        start = None
        if d.get("start") is not None:
            start = _start_from_dict(d["start"])
        goal = _vec(d["goal"], 3, "goal") if d.get("goal") is not None else None
        name = d.get("name") or ""
        if not isinstance(name, str):
            raise ValueError("scene name must be a string")
        return Scene(obstacles, start, goal, name)

    @staticmethod
    def load(path: str | Path) -> "Scene":
        p = Path(path)
        try:
            text = p.read_text()
        except OSError as e:
            raise ValueError(f"{p}: cannot read scene file ({e.strerror or e})") from None
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError:
            raise ValueError(f"{p}: invalid YAML in scene file") from None
        try:
            return Scene.from_dict(data)
        except ValueError as e:
            raise ValueError(f"{p}: {e}") from None


_FIELDS = {
    "box": (Box, {"center", "half_extents", "quat"}),
    "cylinder": (Cylinder, {"center", "radius", "half_length", "axis"}),
    "sphere": (Sphere, {"center", "radius"}),
    "wall": (Wall, {"start", "end", "z_min", "z_max", "thickness"}),
}


def _obstacle_from_dict(o: Any, i: int) -> Obstacle:
    where = f"obstacles[{i}]"
    if not isinstance(o, dict):
        raise ValueError(f"{where}: expected a mapping, got {o!r}")
    kind = o.get("type")
    if kind not in _FIELDS:
        raise ValueError(f"{where}: type must be one of {', '.join(_FIELDS)}, got {kind!r}")
    cls, allowed = _FIELDS[kind]
    args = {k: v for k, v in o.items() if k != "type"}
    extra = set(args) - allowed
    if extra:
        raise ValueError(f"{where}: unknown key(s) for {kind}: {', '.join(sorted(extra))}")
    required = {f.name for f in dataclasses.fields(cls)
                if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING}
    missing = sorted(required - set(args))
    if missing:
        raise ValueError(f"{where}: {kind} is missing {', '.join(missing)}")
    try:
        return cls(**args)
    except TypeError as e:
        raise ValueError(f"{where}: {kind}: {e}") from None
    except ValueError as e:
        raise ValueError(f"{where}: {e}") from None


def _start_from_dict(s: Any) -> Pose:
    if not isinstance(s, dict) or "position" not in s:
        raise ValueError("start must be a mapping with position and yaw or quat")
    extra = set(s) - {"position", "yaw", "quat"}
    if extra:
        raise ValueError(f"unknown start key(s): {', '.join(sorted(extra))}")
    p = _vec(s["position"], 3, "start position")
    if "quat" in s:
        q = check_unit_quaternion(s["quat"], "start quat")
    else:
        yaw = float(s.get("yaw", 0.0))
        q = quat_from_euler(0.0, 0.0, yaw)
    return Pose(p, q)
