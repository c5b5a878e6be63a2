"""The field's rays off the control tick: one image's survey and map rays, on a frozen field.

Each new image (at ``rate_hz``) the tick puts a :class:`FieldQuery` in its query slot: the
image's field frozen (:func:`.field.frozen`: its code and camera pose, so the next image does
not change the answers), the camera position and the goal. :func:`sample_field` (pure) queries
the field along the survey's 26 rays and the map's 49, the costly part of a selection (75 rays
through the network's head), and the result comes back through the sample slot. The tick then
marks the map and scores the survey from the sample (cheap numpy; the map and the memory stay
the tick's alone, so nothing is shared between threads but the two frozen values).

Who runs :func:`sample_field`: the daemon's ``field`` task on the clock's ``planner`` lane (its
own thread on wall time, inline on simulated time), published at once; elsewhere (the direct
engine, tests) :meth:`LockstepPlanner.sample` inside the tick, so those flights are what they
were with the rays in the tick.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ...geometry import Pose
from .config import GuidanceConfig
from .field import CollisionField, camera_yaw, ray_samples
from .selector import SurveyRays, survey_rays


@dataclass(frozen=True)
class FieldQuery:
    epoch: int  # the layer's goal count: a sample for an earlier goal is dropped
    t: float  # the tick's instant (s)
    cam: np.ndarray  # camera position (W) the rays start at
    goal: np.ndarray  # mission goal (W): the survey's goal bearing
    field: CollisionField  # the image's field, frozen
    view: Pose  # the image's camera pose (which image this is)


@dataclass(frozen=True)
class FieldSample:
    epoch: int
    t: float  # the query's instant
    view: Pose
    survey: SurveyRays | None
    map_yaws: np.ndarray  # (H,) world headings of the map rays
    map_ok: np.ndarray  # (H, S) free samples
    map_ds: np.ndarray  # (S,) their depths
    compute_ms: float  # wall time of sample_field


def sample_field(cfg: GuidanceConfig, query: FieldQuery, with_map: bool = True) -> FieldSample:
    """The survey's and (``with_map``) the map's rays for one query, from the query alone (safe
    on another thread: the field is frozen)."""
    t0 = time.perf_counter()
    rays = survey_rays(query.field, cfg, query.cam, query.goal)
    if with_map:
        half = cfg.fov_fraction * query.field.half_fov
        yaws = camera_yaw(query.view) + np.linspace(-half, half, cfg.map_headings)
        ok, ds = ray_samples(query.field, query.cam, yaws, cfg.ray_start_m, cfg.map_step_m,
                             cfg.map_depth)
    else:
        yaws, ok, ds = np.zeros(0), np.zeros((0, 0), bool), np.zeros(0)
    return FieldSample(query.epoch, query.t, query.view, rays, yaws, ok, ds,
                       (time.perf_counter() - t0) * 1e3)
