"""The controller side of a lockstep episode ("brains"), all around the same NeuralNMPC.

* ``nmpc``: the daemon's perception-to-setpoint chain in process: depth frame -> the daemon's
  preprocessing (:class:`DepthPreprocessor`, hole filling) -> the shipped model's encoder -> latent
  paired with the *estimated* pose at capture time (:class:`PoseHistory`, as the daemon does) ->
  ``NeuralNMPC.set_image``; odometry -> ``set_odometry``; 100 Hz ``step``. The daemon's stale-depth
  rule (no usable image for ``stale_depth_s`` -> zero setpoint) is applied.
* ``no-avoidance``: the same NMPC with ``set_avoidance(False)``. The avoidance flag multiplies both
  the collision cost and the constraint (``colpred_daemon.control.ocp``), so with it off no head
  term enters the problem and the image cannot change the command: the solver built for the
  oracle is reused with avoidance off and a fixed code at the camera rate; no image is rendered
  (the same commands as the daemon with ``avoidance off``, much faster, and no model needed).
* ``oracle``: the same NMPC with :class:`ObstacleSetHead`: each control step it gets the
  ``max_obstacles`` world obstacles nearest to the vehicle (exact geometry, privileged).

``nmpc`` and ``oracle`` run the guidance layer above the NMPC (``spec.guidance``;
:mod:`colpred_daemon.control.guidance`): ``nmpc`` queries the network's field of the current
image, ``oracle`` the exact geometry (:class:`ExactField`) restricted to what the camera sees.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from colpred_daemon.geometry import (CameraModel, CameraMount, Pose, PoseSample, quat_to_euler,
                                     quat_to_rot)
from colpred_daemon.runtime.pose_history import PoseHistory

from .camera import SimFrame
from .vehicle import OdometrySample


@dataclass
class HoldCommand:
    """A zero-velocity command with a status (what the daemon sends while it waits)."""

    status: str
    ok: bool = False
    forward: float = 0.0
    right: float = 0.0
    down: float = 0.0
    yaw_rate: float = 0.0
    scores: Any = None
    solve_time_s: float | None = None
    x_horizon: Any = None
    u_horizon: Any = None


class ExactField:
    """The oracle's collision field: exact clearance, but only where the camera of the current
    view sees (inside its FOV, up to d_max), as the network's field: the comparison stays fair."""

    def __init__(self, prims: Any, camera: CameraModel, clearance_m: float) -> None:
        self.prims = prims
        self.camera = camera
        self.half_fov = float(camera.alpha_h)
        self.clearance_m = float(clearance_m)
        self._view: Pose | None = None

    def set_view(self, camera_pose: Pose) -> None:
        self._view = camera_pose

    def view(self) -> Pose | None:
        return self._view

    def frozen(self) -> "ExactField":
        """This view's field (a copy: the next set_view does not change it)."""
        return copy.copy(self)

    def free(self, points_w: np.ndarray) -> np.ndarray:
        from tools.worlds.clearance import clearance

        pts = np.asarray(points_w, dtype=float).reshape(-1, 3)
        if self._view is None:
            return np.zeros(len(pts), bool)
        c = (pts - self._view.p) @ self._view.rot  # in the camera frame (optical, z forward)
        z = c[:, 2]
        cam = self.camera
        in_view = ((z > 0) & (z <= cam.d_max) & (np.abs(c[:, 0]) <= z * math.tan(cam.alpha_h))
                   & (np.abs(c[:, 1]) <= z * math.tan(cam.alpha_v)))
        return in_view & (clearance(self.prims, pts) > self.clearance_m)


def exact_field_clearance(spec: Any) -> float:
    """Camera clearance the oracle's field calls free: its constraint's radius (oracle_head) +
    3 cm. Not more: where the NMPC may fly, the field must not call every ray blocked."""
    return spec.drone_radius + float(np.linalg.norm(spec.mount.position)) + 0.08


@dataclass
class NMPCBrain:
    ctrl: Any  # NeuralNMPC
    mount: CameraMount
    mode: str = "nmpc"  # nmpc | no-avoidance | oracle
    encoder: Any = None
    preprocess: Any = None
    oracle_obstacles: list | None = None
    oracle_slots: int = 8
    oracle_prims: Any = None  # scene primitives in the order of oracle_obstacles
    stale_depth_s: float = 0.5
    history: PoseHistory = field(default_factory=lambda: PoseHistory(maxlen=256, max_extrapolation=0.05))
    last_image_t: float = -math.inf
    images: int = 0
    rejected_frames: int = 0
    guidance: Any = None  # colpred_daemon.control.guidance.Guidance or None
    facing: Any = None  # GuidanceConfig whose face_goal turns toward the goal without the layer
    events: list = field(default_factory=list)  # (t, kind, detail, p) of guidance events

    @property
    def needs_images(self) -> bool:
        return self.mode == "nmpc"

    def reset(self, goal: np.ndarray, speed: float) -> None:
        self.goal, self.speed = np.asarray(goal, dtype=float), float(speed)
        self.ctrl.set_goal(self.goal, self.speed)
        if self.guidance is not None:
            self.guidance.reset()
        self.ctrl.set_avoidance(self.mode != "no-avoidance")
        self._next_fake_image = 0.0
        if self.mode == "no-avoidance":  # any valid code: avoidance off multiplies the head by 0
            from colpred_daemon.control.heads import obstacle_params

            self._fixed_code = obstacle_params([], self.oracle_slots)

    @property
    def ctrl_n_z(self) -> int:
        head = getattr(self.ctrl, "head", None)
        return int(head.n_z) if head is not None else int(getattr(self.ctrl, "n_z"))

    def on_odometry(self, s: OdometrySample) -> None:
        self.history.add(PoseSample(s.t, s.p.copy(), s.q.copy(), s.v.copy()))

    def on_frame(self, frame: SimFrame) -> None:
        at = self.history.at(frame.stamp)
        if at is None:  # no pose for the capture time: the daemon drops the frame
            self.rejected_frames += 1
            return
        # The device delivers metres (0 = no data); the daemon preprocesses that.
        # (a gap longer than the stale-depth limit: the near-field guard forgets the frame
        # before, as in the daemon)
        g = getattr(self.guidance, "cfg", None)
        depth_field = g is not None and g.field == "depth"  # the layer's, as in the daemon
        img, measured = self.preprocess.process_stamped_measured(
            frame.depth_m, frame.stamp, self.stale_depth_s, measured=depth_field)
        z = self.encoder.encode(img)
        if measured is not None:
            from colpred_daemon.perception.profile import depth_profile

            profile = depth_profile(measured, self.preprocess.camera, g.depth_clearance_m)
            self.ctrl.set_image(z, self.mount.camera_pose(at.pose), profile=profile)
        else:
            self.ctrl.set_image(z, self.mount.camera_pose(at.pose))
        self.last_image_t = frame.stamp
        self.images += 1

    def step(self, t: float) -> Any:
        latest = self.history.latest()
        if latest is None:
            return HoldCommand("no_pose_hold")
        self.ctrl.set_odometry(latest.p, latest.q, latest.v)
        if self.mode == "oracle":
            from colpred_daemon.control.heads import obstacle_params

            obs = self.oracle_obstacles
            if len(obs) > self.oracle_slots:  # nearest by exact distance (vectorized, one call)
                from tools.worlds.clearance import primitive_distances

                d = primitive_distances(self.oracle_prims, latest.p[None])[0]
                obs = [obs[i] for i in np.argsort(d, kind="stable")[: self.oracle_slots]]
            theta = obstacle_params(obs, self.oracle_slots)
            cam = self.mount.camera_pose(latest.pose)
            self.ctrl.set_image(theta, cam)
            if isinstance(getattr(self.guidance, "field", None), ExactField):
                self.guidance.field.set_view(cam)
            self.last_image_t = t
        elif self.mode == "no-avoidance" and t >= self._next_fake_image - 1e-9:
            self._next_fake_image = t + 1.0 / 30.0
            self.ctrl.set_image(self._fixed_code, self.mount.camera_pose(latest.pose))
            self.last_image_t = t
        if t - self.last_image_t > self.stale_depth_s and self.images > 0:
            return HoldCommand("stale_depth_hold")
        from colpred_daemon.control.guidance.step import guided_step

        cmd, ref = guided_step(self.guidance, self.ctrl, t, latest.p, latest.q, latest.v,
                               self.goal, self.speed, facing=self.facing)
        for ev in ref.events if ref is not None else ():
            self.events.append((t, ev.kind, ev.detail, latest.p.copy()))
        return cmd


# -- world obstacles for the oracle head ---------------------------------------------------------
def oracle_obstacles(scene: Any) -> list:
    """Scene obstacles as :mod:`colpred_daemon.control.heads` obstacles (exact or enclosing).

    Spheres, vertical cylinders and boxes rotated about z only are exact; any other orientation is
    replaced by the smallest yaw-aligned box that encloses it (conservative).
    """
    from colpred_daemon.control.heads import BoxObstacle, CylinderObstacle, SphereObstacle
    from tools.worlds.scene import Box, Cylinder, Sphere, Wall

    out: list = []
    for o in scene.obstacles:
        if isinstance(o, Wall):
            o = o.as_box()
        if isinstance(o, Sphere):
            out.append(SphereObstacle(tuple(o.center), float(o.radius)))
        elif isinstance(o, Cylinder):
            ax = o.axis_vector
            if abs(abs(ax[2]) - 1.0) < 1e-9:
                out.append(CylinderObstacle(tuple(o.center), float(o.radius), float(o.half_length)))
            else:  # enclosing axis-aligned box of a tilted capped cylinder
                ext = np.abs(ax) * o.half_length + o.radius * np.sqrt(np.clip(1 - ax * ax, 0, 1))
                out.append(BoxObstacle(tuple(o.center), tuple(ext), 0.0))
        elif isinstance(o, Box):
            r = quat_to_rot(o.quat)
            roll, pitch, yaw = quat_to_euler(o.quat)
            if abs(roll) < 1e-9 and abs(pitch) < 1e-9:
                out.append(BoxObstacle(tuple(o.center), tuple(o.half_extents), float(yaw)))
            else:
                ext = np.abs(r) @ o.half_extents  # world-axis-aligned enclosing half extents
                out.append(BoxObstacle(tuple(o.center), tuple(ext), 0.0))
        else:
            raise ValueError(f"oracle: unsupported obstacle {type(o).__name__}")
    return out


# -- construction ------------------------------------------------------------------------------------
ORACLE_SLOTS = 8


def nmpc_config(spec: Any) -> Any:
    """The NMPC config of an episode: ``spec.nmpc_file`` or the daemon's defaults
    (config/nmpc.yaml if present), at the episode's speed (v_max raised to fit it)."""
    from colpred_daemon.control.config import NMPCConfig

    return at_speed(load_nmpc_config(NMPCConfig, getattr(spec, "nmpc_file", None)), spec.speed)


def at_speed(cfg: Any, speed: float) -> Any:
    """``cfg`` flown at ``speed``: v_max raised to 1.2 x speed if below (the solver the
    simulator and ``tools.bench nmpc --speed`` build for it)."""
    from dataclasses import replace

    return replace(cfg, speed=speed, v_max=max(cfg.v_max, speed * 1.2))


def load_nmpc_config(cls: type, file: str | None = None) -> Any:
    """The ``nmpc:`` section of ``file`` (a mission YAML or a bare section; default
    config/nmpc.yaml; over the files it ``extends:``) as ``cls``, validated; ``cls()`` where
    there is no such file."""
    from pathlib import Path

    from colpred_daemon.config import load_layered

    path = Path(file) if file else Path(__file__).resolve().parents[2] / "config" / "nmpc.yaml"
    if file or path.is_file():
        return load_layered(cls, nmpc_file_layers(path), "nmpc")
    return cls()


NMPC_FILE_SECTIONS = ("nmpc", "guidance")  # what the simulator reads of an --nmpc file


def nmpc_file_layers(file: Any) -> list[tuple[Any, dict[str, Any]]]:
    """An ``--nmpc`` file and the files it ``extends:``, the first base first, each as sections:
    a file with neither an ``nmpc:`` nor a ``guidance:`` key is a bare nmpc section and reads as
    ``{"nmpc": it}``, so that a bare file and a sectioned one can extend each other (and a file
    that changes only the guidance of the one it extends needs no empty ``nmpc:``)."""
    from dataclasses import fields

    from colpred_daemon.config import ConfigError, read_yaml_layers
    from colpred_daemon.control.config import NMPCConfig

    nmpc_keys = {f.name for f in fields(NMPCConfig)}
    layers = []
    for p, d in read_yaml_layers(file):
        if not any(k in d for k in NMPC_FILE_SECTIONS):
            d = {"nmpc": d}
        for k in d:  # next to sections, a bare key would be read by nothing: say so
            if k in nmpc_keys:
                raise ConfigError(p, k, "an nmpc key at top level next to sections (expected it "
                                  "under nmpc:)")
        layers.append((p, d))
    return layers


def flat_nmpc_file(file: Any) -> bytes | None:
    """The merged sections of an ``--nmpc`` file that ``extends:`` another, as one YAML file (for
    a cluster node, which gets that file alone, not its bases); None for a file without it."""
    import yaml

    from colpred_daemon.config import merge_sections

    layers = nmpc_file_layers(file)
    if len(layers) == 1:
        return None
    names = " over ".join(str(p) for p, _ in reversed(layers))
    text = yaml.safe_dump(merge_sections([d for _, d in layers]), sort_keys=False)
    return f"# {names}, merged (its extends: resolved)\n{text}".encode()


_MODELS: dict[str, Any] = {}


def load_shipped_model(model_dir: str, camera: CameraModel) -> tuple[Any, Any]:
    """(LoadedModel, Encoder), cached per process."""
    from colpred_daemon.perception.encoder import Encoder
    from colpred_daemon.perception.model_file import load_model

    if model_dir not in _MODELS:
        model = load_model(model_dir, expected_camera=camera)
        _MODELS[model_dir] = (model, Encoder.from_model(model, device="cpu", threads=1))
    return _MODELS[model_dir]


_CONTROLLERS: dict[tuple, Any] = {}
ORACLE_K = 8.0  # logit per metre of the oracle head (ObstacleSetHead's k)


def oracle_head(spec: Any, cfg: Any) -> Any:
    """The exact-geometry head of ``oracle`` (and ``no-avoidance``, which switches it off).

    Its constraint is "camera clearance >= drone radius + camera offset + 5 cm" (the constraint
    is on the camera position; this radius holds the whole airframe sphere) *whatever*
    ``collision_bound`` is: the bound is the network's safety margin, so the head's logit is
    offset to put exp(logit)/2 = collision_bound exactly at that radius.
    """
    from colpred_daemon.control.heads import ObstacleSetHead

    clearance = spec.drone_radius + float(np.linalg.norm(spec.mount.position)) + 0.05
    k = ORACLE_K
    # k (r - d) <= ln(2 b)  <=>  d >= r - ln(2 b) / k: choose r so that this is the clearance
    radius = clearance + math.log(2.0 * cfg.collision_bound) / k
    if radius <= 0:
        raise ValueError(f"nmpc.collision_bound {cfg.collision_bound} is too small for the oracle "
                         f"head (needs > {math.exp(-k * clearance) / 2:.3f})")
    return ObstacleSetHead(ORACLE_SLOTS, radius, k)


def episode_solver(spec: Any) -> tuple[Any, Any, Any]:
    """(NeuralNMPC, nmpc config, encoder or None) for the spec; one cache per process for both
    engines. A new episode resets the solver and forgets the last episode's inputs (its image
    above all), which is what a daemon restart would give without rebuilding generated code."""
    from colpred_daemon.control.controller import NeuralNMPC

    cfg = nmpc_config(spec)
    if spec.controller in ("oracle", "no-avoidance"):
        head_or_model: Any = oracle_head(spec, cfg)
        key: tuple = ("oracle", cfg, head_or_model.fingerprint())
        encoder = None
    else:
        head_or_model, encoder = load_shipped_model(spec.model_dir, spec.camera_model)
        key = ("network", cfg, str(head_or_model.path))
    if key not in _CONTROLLERS:
        _CONTROLLERS[key] = NeuralNMPC.from_config(cfg, head_or_model, spec.mount)
    ctrl = _CONTROLLERS[key]
    ctrl.reset()
    ctrl.forget_inputs()
    return ctrl, cfg, encoder


def make_brain(spec: Any, scene: Any) -> NMPCBrain:
    """The brain for ``spec.controller`` (the solver from :func:`episode_solver`)."""
    ctrl, _, encoder = episode_solver(spec)
    facing = guidance_config(spec)  # the daemon's: the turn toward the goal, layer or not
    guidance = episode_guidance(spec, ctrl, scene, facing)
    if spec.controller in ("oracle", "no-avoidance"):
        return NMPCBrain(ctrl, spec.mount, spec.controller, oracle_obstacles=oracle_obstacles(scene),
                         oracle_prims=scene.primitives(), oracle_slots=ORACLE_SLOTS,
                         stale_depth_s=spec.stale_depth_s, guidance=guidance, facing=facing)
    pre = spec.preprocessor()  # as the daemon, every frame
    return NMPCBrain(ctrl, spec.mount, spec.controller, encoder=encoder, preprocess=pre,
                     stale_depth_s=spec.stale_depth_s, guidance=guidance, facing=facing)


def guidance_config(spec: Any) -> Any:
    """The episode's guidance settings: the ``guidance:`` section of ``spec.nmpc_file`` if it has
    one (a mission file), else the defaults; ``enabled`` is the spec's (off for no-avoidance,
    which has no field to look at)."""
    from dataclasses import replace
    from pathlib import Path

    from colpred_daemon.config import load_layered
    from colpred_daemon.control.guidance import GuidanceConfig

    cfg = GuidanceConfig()
    file = getattr(spec, "nmpc_file", None)
    if file:  # over the files it extends, as its nmpc: section
        cfg = load_layered(GuidanceConfig, nmpc_file_layers(Path(file)), "guidance")
    return replace(cfg, enabled=bool(getattr(spec, "guidance", False))
                   and spec.controller != "no-avoidance")


def collision_field(spec: Any, ctrl: Any, scene: Any, cfg: Any) -> Any:
    """The field the guidance layer (settings ``cfg``) of ``spec.controller`` queries."""
    from colpred_daemon.control.guidance import DepthField, NetworkField

    if spec.controller == "oracle":
        return ExactField(scene.primitives(), spec.camera_model, exact_field_clearance(spec))
    if cfg.field == "depth":
        return DepthField(ctrl, cfg.depth_clearance_m)
    return NetworkField(ctrl, cfg.free_margin_logit)


def episode_guidance(spec: Any, ctrl: Any, scene: Any, cfg: Any) -> Any:
    """The guidance layer of a direct-engine episode with settings ``cfg``
    (:func:`guidance_config`), or None when off."""
    from colpred_daemon.control.guidance import Guidance

    if not cfg.enabled:
        return None
    return Guidance(cfg, collision_field(spec, ctrl, scene, cfg), spec.mount)


