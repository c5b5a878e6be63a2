"""The ``guidance:`` section of a mission YAML: the layer that picks the NMPC's sub-goal.

Defaults were chosen on tuning seeds >= 1000 of the detour worlds (tools.worlds.scenarios
behind_wall / window / dead_end), never on the benchmark seeds 0-99. Units SI (m, s, rad).
"""
from __future__ import annotations

import math
from dataclasses import dataclass


FIELDS = ("network", "depth")


@dataclass(frozen=True)
class GuidanceConfig:
    # Off (the default): the NMPC gets the mission goal itself (the paper's reactive use). Every
    # detour family holds on the benchmark at both speeds (docs/benchmarks.md, detour worlds);
    # it stays off by default because the corridor and forest rows of the avoidance work (issue
    # 11, every speed) were flown without it: turning it on for every mission means flying
    # those again. A mission that needs detours turns it on.
    enabled: bool = False
    # Re-selection rate of the sub-goal (the field is queried at most this often, and only with
    # an image); the stall detector and memory run every control tick.
    rate_hz: float = 10.0
    # Candidate headings: `headings` rays spread over +-fov_fraction of the camera's half FOV
    # (outside it the network only knows "outside the view").
    headings: int = 25
    fov_fraction: float = 0.85
    # Each ray is sampled every ray_step_m from ray_start_m up to look_ahead_m (the NMPC's range
    # limit, 0.6 d_max = 3 m: deeper points are judged at that depth anyway).
    ray_start_m: float = 0.4
    ray_step_m: float = 0.2
    look_ahead_m: float = 3.0
    # With the straight line blocked, the layer steps in only once the horizontal speed is
    # below this fraction of the reference speed (the NMPC alone swerves around pillars; at 0.5
    # it stepped in as the NMPC slowed to 0.5-0.65 m/s between them, braked and turned in
    # place toward paths over a map the pillars' bands clutter, and spun there: corridor
    # 1004, 1007, 1017. In front of a wall or a dead end's closed end the NMPC stops anyway).
    intervene_speed: float = 0.2
    # ... and has been for intervene_s (between pillars the NMPC slows down for a moment and
    # picks up again; in front of a wall it stays stopped).
    intervene_s: float = 1.0
    # After a new goal the NMPC gets this long to reach that pace before a blocked line lets the
    # layer step in (the start is no slowing down in front of something: with a pillar within
    # look_ahead_m of the start, the layer stepped in at the first image and lost the vehicle
    # among the first pillars, corridor 7, 41, 79 with the layer on). 0: at once, at rest.
    start_grace_s: float = 2.0
    # A ray whose first blocked sample is shallower than this marks its heading blocked from
    # the cell in the memory; a candidate must be free all along (up to look_ahead_m).
    min_free_m: float = 1.2
    # A field point is free if its logit is below the NMPC's own bound less this margin.
    free_margin_logit: float = 0.25
    # The field the layer looks at: "network" (the NMPC's own head, above) or "depth": the
    # depth frame's horizon profile (perception/profile.py: the nearest measured surface per
    # column within depth_clearance_m of the camera's height, the frame as measured, nothing
    # filled: a hole says nothing), a camera point free in front of its column's surface and
    # depth_clearance_m from every surface (the oracle's clearance: drone radius + the camera's
    # offset + 8 cm). The NMPC keeps the network's constraint either way. The fast profiles
    # use "depth": window at 3 m/s under d455, tuning seeds 1000-1079, network 53/80, measured
    # profile 67/80 (the exact geometry, a diagnosis, 33/40 on 1000-1039); benchmark seeds
    # 67 -> 78 % (docs/benchmarks.md "The layer's own field").
    field: str = "network"
    depth_clearance_m: float = 0.43
    # Extra cost (m) of an open ray next to a blocked one (it grazes a corner).
    graze_m: float = 0.5
    # The sub-goal is put at least this far along the chosen ray, beyond the NMPC's arrival
    # ramp (nmpc.arrival_radius), so the vehicle does not brake toward a moving carrot.
    carrot_m: float = 2.5
    # Scan in place (zero translation) at this yaw rate when no ray in view is open; the scan
    # ends at a way whose heuristic length is within scan_accept_m of the straight distance.
    # Every turn in place (scan, align, look) runs at this rate. 1.8 = the NMPC's own
    # yaw_rate_max: the layer's turns are where a detour loses its time (tuning seeds, 1.2 ->
    # 1.8: dead_end 53 -> 58 of 60 at 1.5 m/s, docs/benchmarks.md "Faster turns in place").
    scan_yaw_rate: float = 1.8
    scan_accept_m: float = 2.0
    # Turn in place toward the reference when it is this far off the heading and the vehicle
    # is this slow: at v = 0 the NMPC's velocity cost does not depend on the yaw (no gradient).
    align_angle: float = 1.0
    align_speed: float = 0.3
    # That turn toward the goal also with the layer off (enabled: false): at rest with the goal
    # behind, the NMPC alone hovers (control/guidance/facing.py).
    face_goal: bool = True
    # After such a turn the reference it turned toward is held this long (a newer sub-goal far
    # off the heading waits; one in front is taken at once).
    hold_s: float = 2.0
    # A detour's sub-goal that far off the heading at speed: this reference speed (brake), then
    # the turn in place.
    brake_speed: float = 0.1
    # Closer than this to the goal with the goal out of view: stop and turn to look at it (at
    # most once per look_interval_s).
    look_at_goal_m: float = 3.0
    look_interval_s: float = 4.0
    # Stall: the distance to the goal has not improved by stall_progress_m for stall_window_s.
    stall_window_s: float = 6.0
    stall_progress_m: float = 0.5
    # ... unless the vehicle has moved this far from where the window began (along a wall to
    # the opening in it the distance to the goal hardly changes: no stall)
    stall_travel_m: float = 2.0
    # After a stall: explore (the goal's distance weighs explore_goal_weight in the choice)
    # until explore_s have passed or the vehicle is explore_distance_m from where it stalled.
    explore_s: float = 8.0
    explore_distance_m: float = 2.5
    explore_goal_weight: float = 0.2
    # Memory (odometry frame): coarse cells, exponential decay (drift only blurs it).
    cell_m: float = 1.0
    half_life_s: float = 40.0
    visit_weight: float = 0.15  # score per second spent in the candidate's end cell
    blocked_weight: float = 1.0  # score of a heading found blocked from this cell
    turn_weight: float = 0.3  # score per rad away from the previous choice (hysteresis)
    # The local map and its path (occupancy.py): with the line blocked, the sub-goal follows a
    # path over what the field has shown (unknown cells optimistic) instead of the best ray.
    planner: bool = True
    map_cell_m: float = 0.2
    map_size_m: float = 80.0
    map_forget_s: float = 60.0
    map_headings: int = 49  # rays per image into the map (finer than `headings`)
    map_step_m: float = 0.1
    # Depth (m) of the map's rays; 0: look_ahead_m. The network's field knows 3 m (its range
    # limit); the depth field knows the frame's range.
    map_depth_m: float = 0.0
    map_fill_m: float = 0.25  # join two neighbouring rays' hits closer than this
    plan_radius_m: float = 8.0
    plan_rate_hz: float = 5.0
    # Planning runs off the control tick (planner.py): a plan is published this long after the
    # instant its map snapshot describes, or later if it takes longer (on simulated time exactly
    # this: the model of its cost; measured p99 16 ms quiet, 54 ms at load 6.8 on the 2-core
    # machine). A plan older than plan_max_age_s is not used (the ray selector instead).
    plan_latency_s: float = 0.1
    plan_max_age_s: float = 1.0
    unknown_cost: float = 0.3  # extra cost per m of unknown cells over seen-free ones
    near_cost: float = 4.0  # extra cost per m at a blocked cell, fading to 0 at near_band_m
    near_band_m: float = 0.8
    # The sub-goal: the path point path_lookahead_m along the path (pulled back until no
    # blocked cell lies between it and the camera).
    path_lookahead_m: float = 1.5
    # The path keeps within leash_m of the segment from where the detour began to the goal,
    # twice that once nothing is left inside (a search that doubles: one side of a long wall,
    # then the other, then farther), never wider than leash_max_m (plans that keep failing
    # doubled it without bound: 1e47 m in a corridor; beyond the plan window's reach a wider
    # leash changes nothing anyway).
    leash_m: float = 4.5
    leash_max_m: float = 18.0
    # A narrow passage on the path (clearance below gap_clear_m within gap_ahead_m): first to
    # a point lineup_m in front of it on its axis, then through (lineup_m 0: off).
    gap_clear_m: float = 0.45
    gap_ahead_m: float = 4.0
    lineup_m: float = 1.2
    lineup_tol_m: float = 0.25
    # A passage a plan found is lined up with and flown through for this long after the last
    # plan that found it, while the newer plans find none (the map's channel through a slot
    # flickers shut for single views: 0.8 s in window 1004; 1.5 s gave window 14/20, 3 s 16/20
    # on tuning seeds); 0: only the newest plan's.
    passage_hold_s: float = 3.0
    # ... and only while it lies within this angle of the heading (rad): one behind the vehicle
    # (a dead end's skewed "passage", as it left the U) turned it round (dead end 1072).
    passage_hold_angle: float = 0.5 * math.pi
    # Detouring with the goal out of view: stop and turn to look toward it every this many m
    # (0: never).
    look_every_m: float = 2.0
    look_max_angle: float = 2.0  # ... only with the goal at most this far off the heading (rad)
    # ... and not when the map's first blocked cell on the line to the goal was hit head on by
    # a ray heading within look_known_angle of the goal's bearing (0: always look).
    look_known_angle: float = 0.4
    # A new path that turns back on the last sub-goal must be this much cheaper (m).
    switch_margin_m: float = 2.0
    # A path round the other side of the line to the goal than the one the plans went round
    # so far must be this much cheaper than the best way round that side (m; 0: off).
    side_margin_m: float = 3.0
    stall_block_s: float = 15.0  # after a stall, the cells ahead count as blocked this long
    # The way refused: following a path's sub-goal (not braking, not turning in place) slower
    # than refuse_speed for refuse_s is a stall at once (the NMPC's constraint will not take
    # that way, e.g. into the corner of a dead end that the map shows open): the cells toward
    # the sub-goal are blocked as after a stall and the path is planned again.
    refuse_speed: float = 0.15
    refuse_s: float = 2.5
    # ... and led through a lined-up passage, moving less than refuse_through_speed x refuse_s
    # along its axis in refuse_s (0: off).
    refuse_through_speed: float = 0.3

    @property
    def map_depth(self) -> float:
        """Depth (m) of the map's rays."""
        return self.map_depth_m or self.look_ahead_m

    def validate(self) -> None:
        positive = ("rate_hz", "fov_fraction", "ray_step_m", "look_ahead_m", "min_free_m",
                    "carrot_m", "scan_yaw_rate", "scan_accept_m", "align_angle", "hold_s", "look_at_goal_m", "look_interval_s", "stall_window_s",
                    "stall_progress_m", "stall_travel_m", "explore_s", "explore_distance_m", "cell_m", "half_life_s",
                    "map_cell_m", "map_size_m", "map_forget_s", "map_step_m", "map_fill_m",
                    "plan_radius_m", "plan_rate_hz", "plan_latency_s", "plan_max_age_s", "near_band_m", "path_lookahead_m", "leash_m", "leash_max_m", "switch_margin_m", "stall_block_s",
                    "gap_clear_m", "gap_ahead_m", "lineup_tol_m", "brake_speed", "refuse_speed", "refuse_s", "look_max_angle",
                    "passage_hold_angle", "depth_clearance_m")
        for name in positive:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        for name in ("ray_start_m", "free_margin_logit", "graze_m", "intervene_speed", "intervene_s", "start_grace_s", "align_speed", "explore_goal_weight", "visit_weight", "blocked_weight", "turn_weight",
                     "unknown_cost", "near_cost", "lineup_m", "look_every_m", "passage_hold_s", "side_margin_m",
                     "refuse_through_speed", "look_known_angle", "map_depth_m"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        if self.field not in FIELDS:
            raise ValueError(f"field must be one of {', '.join(FIELDS)}, got {self.field!r}")
        if self.map_headings < 3:
            raise ValueError(f"map_headings must be >= 3, got {self.map_headings}")
        if self.headings < 3:
            raise ValueError(f"headings must be >= 3, got {self.headings}")
        if self.fov_fraction > 1.0:
            raise ValueError(f"fov_fraction must be in (0, 1], got {self.fov_fraction}")
        if not self.ray_start_m + self.ray_step_m <= self.min_free_m <= self.look_ahead_m:
            raise ValueError("need ray_start_m + ray_step_m <= min_free_m <= look_ahead_m, got "
                             f"{self.ray_start_m} + {self.ray_step_m}, {self.min_free_m}, "
                             f"{self.look_ahead_m}")
        if self.plan_max_age_s <= self.plan_latency_s + 1.0 / self.plan_rate_hz:
            raise ValueError("plan_max_age_s must exceed plan_latency_s + 1 / plan_rate_hz (a plan "
                             f"must be usable before the next one), got {self.plan_max_age_s} <= "
                             f"{self.plan_latency_s} + 1 / {self.plan_rate_hz}")
        if self.leash_max_m < self.leash_m:
            raise ValueError(f"leash_max_m must be >= leash_m, got {self.leash_max_m} < "
                             f"{self.leash_m}")
        for name in ("align_angle", "passage_hold_angle"):
            if getattr(self, name) > math.pi:
                raise ValueError(f"{name} must be <= pi, got {getattr(self, name)}")
