"""Simulated sensing: the parts a simulated depth camera and a simulated odometry are made of.

A :class:`tools.sim.camera.SimDepthCamera` is a renderer (exact geometry from the true pose) plus
an ordered tuple of :class:`CameraEffect` parts; a :class:`tools.sim.vehicle.Odometry` is a
sampler of the true state plus a tuple of :class:`OdometryEffect` parts. Each part is a frozen
dataclass holding its numbers; the camera and the odometry call every part's hooks in order and
know nothing of any one of them. Named presets (:data:`PRESETS`: ``ideal``, ``d455``, ``harsh``)
are such tuples; docs/benchmarks.md gives their numbers and where each comes from.

Camera image convention inside the parts: float64 metres along z_C on the device grid,
``np.inf`` = nothing hit within the render range, ``0`` = no measurement (as a D455 reports both a
stereo failure and a surface it cannot range). ``truth`` is the noise-free rendered image in the
same convention (parts that model geometry-driven failures look at it, never at another part's
noise). The camera finally writes what a device would: float32 metres, 0 = no measurement, and,
where nothing was hit and no part turned it into 0, a far reading beyond d_max (an ideal device).

Randomness: one seeded generator per camera and one per odometry, drawn in a fixed amount per
frame / sample whatever the image shows; the same seed gives the same bytes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Optics:
    """What camera parts need of the device camera (pixels, metres)."""

    width: int
    height: int
    fx: float
    d_max: float


def _check_numbers(part: Any) -> None:
    """Every number of a part is finite and >= 0 (one-line error naming the part and field)."""
    for name, v in vars(part).items():
        if isinstance(v, (int, float)) and not (math.isfinite(v) and v >= 0):
            raise ValueError(f"sensing {type(part).__name__}.{name} must be >= 0, got {v}")


# -- camera parts ----------------------------------------------------------------------------------
class CameraEffect:
    """One part of the simulated camera; each part overrides the hooks it needs.

    * ``drops(rng)``: called once per capture, before rendering: True = the frame is lost.
    * ``corrupt(z, truth, rng, optics)``: the device image in metres (see the module docstring).
    * ``delay_s``: capture-to-arrival time this part adds.
    * ``render_range_m``: how far the renderer must look for this part (0 = the model's d_max).
    """

    delay_s: float = 0.0
    render_range_m: float = 0.0

    def drops(self, rng: np.random.Generator) -> bool:
        return False

    def corrupt(self, z: np.ndarray, truth: np.ndarray, rng: np.random.Generator,
                optics: Optics) -> np.ndarray:
        return z

    def validate(self) -> None:
        _check_numbers(self)


@dataclass(frozen=True)
class NoReturn(CameraEffect):
    """Pixels the device cannot range read 0: nothing within ``range_m`` (sky, the far end of a
    corridor, surfaces too far to match) and anything nearer than ``min_m`` (stereo minimum Z).
    Surfaces between d_max and ``range_m`` are measured (and mean "free up to d_max")."""

    range_m: float = 6.0
    min_m: float = 0.0

    @property
    def render_range_m(self) -> float:  # type: ignore[override]
        return self.range_m

    def corrupt(self, z, truth, rng, optics):
        return np.where((truth > self.range_m) | (truth < self.min_m), 0.0, z)


@dataclass(frozen=True)
class StereoShadow(CameraEffect):
    """Occlusion shadows of a stereo pair: pixels of the reference imager that the second imager,
    ``baseline_m`` to its ``side``, cannot see (behind a nearer surface, or outside its image)
    read 0. Exact per image row: with disparity d = fx b / z, a pixel u lands at u - d in the
    second image (side "right"), and is hidden when some pixel u' > u lands at or left of it.
    So shadows lie on the left of near objects, and the image's left border loses fx b / z
    columns: what a D455 (depth on the left imager, right imager 95 mm to its right) shows."""

    baseline_m: float = 0.095
    side: str = "right"

    def validate(self) -> None:
        super().validate()
        if self.side not in ("left", "right"):
            raise ValueError(f"sensing StereoShadow.side must be left or right, got {self.side!r}")

    def corrupt(self, z, truth, rng, optics):
        t = truth if self.side == "right" else truth[:, ::-1]
        with np.errstate(divide="ignore"):
            disp = np.where(np.isfinite(t) & (t > 0), optics.fx * self.baseline_m / np.where(t > 0, t, 1.0), 0.0)
        u = np.arange(t.shape[1], dtype=float) + 0.5
        x2 = u[None, :] - disp  # column in the second image
        # min over u' > u of x2(u'): a suffix minimum, shifted by one column
        suffix = np.minimum.accumulate(x2[:, ::-1], axis=1)[:, ::-1]
        after = np.concatenate([suffix[:, 1:], np.full((t.shape[0], 1), np.inf)], axis=1)
        hidden = (x2 >= after) | (x2 < 0.0)
        if self.side != "right":
            hidden = hidden[:, ::-1]
        return np.where(hidden, 0.0, z)


@dataclass(frozen=True)
class EdgeHoles(CameraEffect):
    """Stereo matching fails across depth edges: a pixel whose 3x3 neighbourhood spans more than
    ``jump`` relative depth (nearest vs farthest, "nothing hit" counting as far) reads 0, and so
    does everything within ``width_px`` - 1 pixels of it (both sides of the edge)."""

    jump: float = 0.1
    width_px: int = 1

    def corrupt(self, z, truth, rng, optics):
        import cv2

        far = np.float32(1e4)
        t = np.where(np.isfinite(truth), truth, far).astype(np.float32)
        t = np.where(t > 0, t, far)  # a pixel inside an obstacle has no edge of its own
        hi = cv2.dilate(t, np.ones((3, 3), np.uint8))
        lo = cv2.erode(t, np.ones((3, 3), np.uint8))
        edge = (hi > lo * np.float32(1.0 + self.jump)).astype(np.uint8)
        if self.width_px > 1:
            k = 2 * int(self.width_px) - 1
            edge = cv2.dilate(edge, np.ones((k, k), np.uint8))
        return np.where(edge > 0, 0.0, z)


@dataclass(frozen=True)
class StereoNoise(CameraEffect):
    """Depth noise of a stereo camera: Gaussian, std ``k * z^2`` metres at z metres (a constant
    sub-pixel disparity error seen through z = f b / d). Measured pixels only."""

    k: float = 0.0035

    def corrupt(self, z, truth, rng, optics):
        n = rng.standard_normal(z.shape)
        ok = np.isfinite(z) & (z > 0)
        zz = np.where(ok, z, 0.0)
        noisy = np.maximum(zz + n * (self.k * zz * zz), 1e-3)  # a stereo camera never reads < 0
        return np.where(ok, noisy, z)


@dataclass(frozen=True)
class RandomHoles(CameraEffect):
    """A random share of pixels reads 0 (low texture, speckle), independent per pixel."""

    fraction: float = 0.01

    def validate(self) -> None:
        super().validate()
        if not 0.0 <= self.fraction < 1.0:
            raise ValueError(f"sensing RandomHoles.fraction must be in [0, 1), got {self.fraction}")

    def corrupt(self, z, truth, rng, optics):
        return np.where(rng.random(z.shape) < self.fraction, 0.0, z)


@dataclass(frozen=True)
class FrameDrops(CameraEffect):
    """Each frame is lost with probability ``prob`` (USB / driver drops)."""

    prob: float = 0.02

    def validate(self) -> None:
        super().validate()
        if not 0.0 <= self.prob < 1.0:
            raise ValueError(f"sensing FrameDrops.prob must be in [0, 1), got {self.prob}")

    def drops(self, rng):
        return bool(rng.random() < self.prob)


@dataclass(frozen=True)
class Latency(CameraEffect):
    """Capture (exposure) to arrival at the daemon: each frame arrives at capture + ``seconds``,
    stamped with its capture time (what the device's timestamp gives)."""

    seconds: float = 0.040

    @property
    def delay_s(self) -> float:  # type: ignore[override]
        return self.seconds


# -- odometry parts --------------------------------------------------------------------------------
@dataclass
class Estimate:
    """The odometry reading being built from the true state (W = ENU, B = FLU, radians)."""

    p: np.ndarray
    v: np.ndarray
    roll: float
    pitch: float
    yaw: float
    yaw_rate: float


class OdometryEffect:
    """One part of the simulated odometry: ``apply(est, dt, rng, memory)`` changes the reading
    in place; ``memory`` is this part's own dict in the odometry stream (its random-walk state)."""

    def apply(self, est: Estimate, dt: float, rng: np.random.Generator, memory: dict) -> None:
        raise NotImplementedError

    def validate(self) -> None:
        _check_numbers(self)


@dataclass(frozen=True)
class OdometryNoise(OdometryEffect):
    """White noise on each sample: position (m), velocity (m/s), attitude (rad, each Euler
    angle) and yaw rate (rad/s) standard deviations."""

    pos_std: float = 0.0
    vel_std: float = 0.0
    att_std: float = 0.0
    yaw_rate_std: float = 0.0

    def apply(self, est, dt, rng, memory):
        n = rng.standard_normal(10)  # fixed draw count: the stream does not depend on the flags
        est.p = est.p + self.pos_std * n[0:3]
        est.v = est.v + self.vel_std * n[3:6]
        est.roll += self.att_std * n[6]
        est.pitch += self.att_std * n[7]
        est.yaw += self.att_std * n[8]
        est.yaw_rate += self.yaw_rate_std * n[9]


@dataclass(frozen=True)
class OdometryDrift(OdometryEffect):
    """Slow drift of the estimate's frame, as visual-inertial odometry has in its four unobservable
    directions: a random walk of the position offset (``pos_rw`` m/sqrt(s) per axis) and of yaw
    (``yaw_rw`` rad/sqrt(s)); the yaw drift turns the whole estimated frame about the first sample's
    position, so position, velocity and heading stay consistent with each other."""

    pos_rw: float = 0.0
    yaw_rw: float = 0.0

    def apply(self, est, dt, rng, memory):
        n = rng.standard_normal(4) * math.sqrt(dt)
        origin = memory.setdefault("origin", est.p.copy())
        off = memory["offset"] = memory.get("offset", np.zeros(3)) + self.pos_rw * n[:3]
        yaw = memory["yaw"] = memory.get("yaw", 0.0) + self.yaw_rw * float(n[3])
        c, s = math.cos(yaw), math.sin(yaw)
        rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        est.p = origin + rz @ (est.p - origin) + off
        est.v = rz @ est.v
        est.yaw += yaw


# -- presets -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Sensing:
    """A named set of camera and odometry parts (the camera's rate and the vehicle's velocity loop
    are not sensing parts: 30 Hz and tools.sim.vehicle.QuadrotorParams in every preset)."""

    name: str
    camera: tuple[CameraEffect, ...] = ()
    odometry: tuple[OdometryEffect, ...] = ()

    def validate(self) -> None:
        for part in (*self.camera, *self.odometry):
            part.validate()


# Order matters and follows the device: what cannot be ranged, then geometric stereo failures (on
# the true geometry), then noise on what is measured, then random dropouts of pixels and frames.
PRESETS: dict[str, Sensing] = {
    "ideal": Sensing("ideal"),
    "d455": Sensing(
        "d455",
        camera=(NoReturn(range_m=6.0, min_m=0.4), StereoShadow(baseline_m=0.095), EdgeHoles(0.1, 1),
                StereoNoise(k=0.0035), RandomHoles(0.01), FrameDrops(0.02), Latency(0.040)),
        odometry=(OdometryNoise(pos_std=0.01, vel_std=0.03, att_std=0.005, yaw_rate_std=0.01),
                  OdometryDrift(pos_rw=0.02, yaw_rw=0.002)),
    ),
    "harsh": Sensing(
        "harsh",
        camera=(NoReturn(range_m=4.0, min_m=0.6), StereoShadow(baseline_m=0.095), EdgeHoles(0.05, 2),
                StereoNoise(k=0.007), RandomHoles(0.05), FrameDrops(0.10), Latency(0.060)),
        odometry=(OdometryNoise(pos_std=0.03, vel_std=0.08, att_std=0.01, yaw_rate_std=0.03),
                  OdometryDrift(pos_rw=0.05, yaw_rw=0.005)),
    ),
}


def preset(name: str) -> Sensing:
    if name not in PRESETS:
        raise ValueError(f"unknown sensing preset {name!r} (choose {', '.join(PRESETS)})")
    return PRESETS[name]


# One CLI flag per part: flag -> (part class, the field the flag sets, which stream).
FLAGS: dict[str, tuple[type, str, str]] = {
    "no_return": (NoReturn, "range_m", "camera"),
    "shadows": (StereoShadow, "baseline_m", "camera"),
    "edge_holes": (EdgeHoles, "jump", "camera"),
    "depth_noise": (StereoNoise, "k", "camera"),
    "holes": (RandomHoles, "fraction", "camera"),
    "dropout": (FrameDrops, "prob", "camera"),
    "latency": (Latency, "seconds", "camera"),
    "odom_noise": (OdometryNoise, "pos_std", "odometry"),
    "odom_drift": (OdometryDrift, "pos_rw", "odometry"),
}


def with_overrides(base: Sensing, **values: float | None) -> Sensing:
    """``base`` with the parts named by :data:`FLAGS` set to the given values (None = as in the
    preset; a part the preset lacks is added after its kind's parts, 0 = that part off)."""
    out = base
    changed = []
    for flag, value in values.items():
        if value is None:
            continue
        if flag not in FLAGS:
            raise ValueError(f"unknown sensing flag {flag!r}")
        cls, attr, stream = FLAGS[flag]
        parts = list(getattr(out, stream))
        idx = [i for i, p in enumerate(parts) if isinstance(p, cls)]
        if value == 0:
            parts = [p for p in parts if not isinstance(p, cls)]
        elif idx:
            parts[idx[0]] = replace(parts[idx[0]], **{attr: value})
        else:
            parts.append(cls(**{attr: value}))
        out = replace(out, **{stream: tuple(parts)})
        changed.append(f"{flag}={value:g}")
    if changed:
        out = replace(out, name="+".join([base.name, *changed]))
    out.validate()
    return out


def describe(parts: tuple[Any, ...]) -> list[dict[str, Any]]:
    """Parts as plain data (for result rows and docs): [{"part": "StereoNoise", "k": 0.0035}, ...]."""
    from dataclasses import asdict

    return [{"part": type(p).__name__, **asdict(p)} for p in parts]


__all__ = ["CameraEffect", "EdgeHoles", "Estimate", "FLAGS", "FrameDrops", "Latency", "NoReturn",
           "OdometryDrift", "OdometryEffect", "OdometryNoise", "Optics", "PRESETS", "RandomHoles",
           "Sensing", "StereoNoise", "StereoShadow", "describe", "preset", "with_overrides"]


# -- command line ------------------------------------------------------------------------------------
FLAG_HELP = {
    "no_return": "no-return range (m): nothing hit within it reads 0 (NoReturn)",
    "shadows": "stereo baseline (m) whose occlusion shadows read 0 (StereoShadow)",
    "edge_holes": "relative depth jump across which stereo fails, 0 = off (EdgeHoles)",
    "depth_noise": "depth noise std per m^2 of range, m^-1 (StereoNoise)",
    "holes": "random share of invalid depth pixels (RandomHoles)",
    "dropout": "probability a frame is lost (FrameDrops)",
    "latency": "capture-to-arrival latency of each frame, s (Latency)",
    "odom_noise": "odometry position noise std, m (OdometryNoise)",
    "odom_drift": "odometry position random walk, m/sqrt(s) (OdometryDrift)",
}


def add_sensing_arguments(ap: Any, presets_list: bool = False) -> None:
    """``--sensing`` and one flag per part (each overrides the preset's value; 0 = part off)."""
    ap.add_argument("--sensing", default="ideal",
                    help=f"sensing preset: {', '.join(PRESETS)}" + (" (a comma list)" if presets_list else "")
                    + "; the flags below change one part of it")
    for flag, text in FLAG_HELP.items():
        ap.add_argument("--" + flag.replace("_", "-"), type=float, default=None, help=text)


def sensing_from_args(a: Any, name: str | None = None) -> Sensing:
    """The preset named by ``--sensing`` (or ``name``) with the per-part flags applied."""
    return with_overrides(preset(name or a.sensing), **{f: getattr(a, f) for f in FLAGS})
