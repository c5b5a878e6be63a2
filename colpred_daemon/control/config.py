"""The ``nmpc:`` section of a mission YAML: horizon, bounds, weights, solver choice.

Defaults are LMF-like (paper Sec. V: T = 4 s, N = 10, 1.5 m/s cruise, ~0.43 m wide airframe) and
live in ``config/nmpc.yaml`` too. All units SI (m, s, rad).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

BACKENDS = ("acados", "casadi")
# fatrop (in casadi 3.8) rejects this NLP's stage structure (slacks); ipopt is the reference.
CASADI_SOLVERS = ("ipopt",)
ALTITUDE_REFERENCES = ("goal", "start")


@dataclass(frozen=True)
class NMPCConfig:
    # Receding horizon (paper: T = 4 s sampled in N = 10 shooting intervals) and control rate.
    horizon_s: float = 4.0
    # Speed-aware horizon: > 0 caps the horizon at the time `speed` takes to fly horizon_m
    # (see resolved()), so the plan reaches as far as the camera knows, not 12 m at 3 m/s, and
    # its nodes stay as close together in metres at every speed. 0 = horizon_s at any speed.
    horizon_m: float = 3.5
    nodes: int = 12
    rate_hz: float = 100.0
    # RK4 sub-steps per shooting interval (same discretisation in both backends).
    integrator_steps: int = 2
    # "acados" (SQP-RTI + HPIPM, generated C, the paper's choice) or "casadi" (ipopt to
    # convergence: the reference and a pure-PyPI fallback).
    backend: str = "acados"
    casadi_solver: str = "ipopt"
    casadi_max_iter: int = 100
    # ipopt Hessian: "exact" (second derivatives of the network, slow to evaluate interpreted)
    # or "limited-memory" (L-BFGS).
    casadi_hessian: str = "exact"
    # CasADi graphs the OCP is written in: "SX" (scalar, fastest generated code for small heads)
    # or "MX" (matrix; the network's layers stay mat-vec loops: far smaller C, fast compile).
    symbolics: str = "SX"
    # SQP iterations per control step for acados (1 = real-time iteration).
    rti_iterations: int = 1
    qp_max_iter: int = 50
    # HPIPM on the partially condensed QP: the intervals condensed into `qp_cond_nodes` blocks.
    # 2 blocks made each QP ~1.8x faster but HPIPM hit NaN (status 3) on ~1% of the steps with
    # the constraint active at every node; no condensing (= nodes) never failed in the same loop.
    qp_solver: str = "PARTIAL_CONDENSING_HPIPM"
    qp_cond_nodes: int = 12
    # HPIPM's interior-point settings: SPEED (fastest) | BALANCE | ROBUST (more careful
    # factorizations and step control, for ill-conditioned QPs: NaN solutions, status 3).
    qp_hpipm_mode: str = "SPEED"
    # Terminal braking: the last node's v_x <= terminal_speed_max, so every plan ends (nearly)
    # stopped and the stop itself is inside the checked, collision-free part of the horizon.
    terminal_braking: bool = False
    terminal_speed_max: float = 0.0
    # Stopping-point tail: the collision term of the nodes beyond the plan's stopping point
    # (distance flown during the velocity loop's lag + braking at accel_min, + the margin) is
    # weighted by `stopping_tail_weight` (the `avoid` parameter: h and the cost scale with it).
    # Those nodes lie where the image knows least (behind obstacles, near the frustum's edge);
    # the vehicle can still stop inside the fully constrained part and replans with every image.
    # 1.0 = every node alike (the paper).
    stopping_tail_weight: float = 1.0
    stopping_margin_m: float = 0.5
    # Bounds: 0 <= v_x <= v_max; a_x in [accel_min, accel_max]; |omega_y|, |omega_z| bounded.
    v_max: float = 2.0
    accel_min: float = -3.5
    accel_max: float = 2.5
    pitch_rate_max: float = 0.5
    yaw_rate_max: float = 1.8
    # Reference: horizontal velocity of norm `speed` toward the goal (recomputed every step),
    # ramped down linearly inside `arrival_radius`; altitude held at the goal's or start's z.
    speed: float = 1.5
    arrival_radius: float = 1.0
    altitude_reference: str = "goal"
    # Least-squares weights: world velocity (x, y, z), altitude, inputs (a_x, omega_y, omega_z).
    w_velocity: tuple[float, float, float] = (1.0, 1.0, 1.0)
    w_altitude: float = 2.0
    w_input: tuple[float, float, float] = (0.2, 2.0, 1.0)
    # The paper's w: weight of the exp collision score exp(logit)/2 in the cost. Chosen on tuning
    # seeds (corridor/forest 1000+, never the benchmark's 0-99): with the first model 5 made the
    # vehicle hang back and stall in front of gaps (8/12 corridor successes, 1: 11/12); with the
    # shipped model 1 grazed pillars (10/12), 2 flew 24/24 corridor and 12/12 forest episodes.
    w_collision: float = 2.0
    # Avoidance constraint exp(logit)/2 <= collision_bound. The paper's 0.5 (sigmoid <= 0.5) puts
    # the camera on the learned boundary of the 0.25 m-inflated obstacles, i.e. 3.5 cm from the
    # 0.215 m airframe sphere, and the vehicle passed pillars with 0-2 cm (simulated corridor,
    # tuning seeds 1000-1099: p10 of the min gap 1.2 cm, 93 % success). 0.1 (logit <= ln 0.2, a
    # sigmoid score <= 0.17) moves the boundary out by the network's own uncertainty margin: p10
    # 4.2 cm, 99 % corridor and 99 % forest on the same tuning seeds, ~15 % slower in the corridor.
    avoidance: bool = True
    collision_bound: float = 0.1
    # The exponentials see L tanh(logit / L) (same 0.5 boundary, e^logit capped at e^L; see
    # ocp.py); 0 = the raw logit as in the paper. The trained head reaches logits of +-10 within
    # centimetres; uncapped, e^10 in the Gauss-Newton Hessian made HPIPM fail (status 3) often in
    # the closed loop.
    logit_saturation: float = 8.0
    # Sensing range of the horizon: a predicted camera position deeper (z in C0) than
    # range_limit * d_max of the network's camera is judged at that depth along its own ray (see
    # ocp.range_limited). Beyond d_max the network was trained to say "collision" (outside the
    # FOV), so at cruise speed the 4 s horizon (6 m at 1.5 m/s) would always end "in collision".
    # 0 = off (the paper's raw use). Heads without a camera (oracle) ignore it.
    range_limit: float = 0.6
    # Soft-constraint penalties (L1, L2) on the avoidance slack; 0 and 0 make it hard. A large
    # exact (L1) penalty keeps the solution of a feasible problem unchanged while a momentarily
    # infeasible QP (new image, RTI far from the optimum) degrades instead of failing.
    slack_l1: float = 1000.0
    # Small on purpose: with the trained head a violated node can have h ~ e^10; an L2 weight of
    # 1000 on that slack made HPIPM return NaN on ~1.7 % of the steps, 10 on ~0.3 % (same loop).
    slack_l2: float = 10.0
    # Airframe radius (m): must equal the model's drone_radius (the collision labels were
    # inflated by it); also the default radius of the oracle obstacle head.
    drone_radius: float = 0.25
    # Setpoint mapping: the commanded velocity is the model's v_x + a_x * lookahead (see
    # controller.py); about the time constant of the autopilot's velocity loop.
    setpoint_lookahead_s: float = 0.35
    # Turn the commanded velocity by the heading change over the lookahead too (a sideways
    # component in PX4's heading frame): without it the real velocity lags the heading in a turn
    # by about yaw_rate * tau and the vehicle slides outward of the planned path.
    setpoint_lateral_lead: bool = True
    # Generated-code cache; empty -> ${XDG_CACHE_HOME:-~/.cache}/colpred-daemon/acados.
    cache_dir: str = ""

    @property
    def dt(self) -> float:
        return self.horizon_s / self.nodes

    def resolved(self) -> "NMPCConfig":
        """The config the solver is built with: horizon_s capped by horizon_m / speed (at the
        nominal speed; a lower speed given later through set_goal keeps that horizon, which only
        plans less far ahead than it could)."""
        if self.horizon_m <= 0 or self.speed <= 0:
            return self
        return replace(self, horizon_s=min(self.horizon_s, self.horizon_m / self.speed))

    def validate(self) -> None:
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}")
        if self.casadi_solver not in CASADI_SOLVERS:
            raise ValueError(
                f"casadi_solver must be one of {', '.join(CASADI_SOLVERS)}, got {self.casadi_solver!r}")
        if self.qp_solver not in ("PARTIAL_CONDENSING_HPIPM", "FULL_CONDENSING_HPIPM"):
            raise ValueError(f"qp_solver must be PARTIAL_CONDENSING_HPIPM or FULL_CONDENSING_HPIPM, "
                             f"got {self.qp_solver!r}")
        if self.qp_hpipm_mode not in ("SPEED", "BALANCE", "ROBUST"):
            raise ValueError(f"qp_hpipm_mode must be SPEED, BALANCE or ROBUST, got {self.qp_hpipm_mode!r}")
        if not 1 <= self.qp_cond_nodes <= self.nodes:
            raise ValueError(f"qp_cond_nodes must be in [1, nodes = {self.nodes}], got {self.qp_cond_nodes}")
        if self.symbolics not in ("SX", "MX"):
            raise ValueError(f"symbolics must be SX or MX, got {self.symbolics!r}")
        if self.casadi_hessian not in ("exact", "limited-memory"):
            raise ValueError(f"casadi_hessian must be exact or limited-memory, got {self.casadi_hessian!r}")
        if self.altitude_reference not in ALTITUDE_REFERENCES:
            raise ValueError(f"altitude_reference must be one of {', '.join(ALTITUDE_REFERENCES)}, "
                             f"got {self.altitude_reference!r}")
        positive = ("horizon_s", "rate_hz", "v_max", "accel_max", "pitch_rate_max", "yaw_rate_max",
                    "collision_bound", "drone_radius", "arrival_radius")
        for name in positive:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v}")
        for name in ("nodes", "integrator_steps", "rti_iterations", "qp_max_iter", "casadi_max_iter"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not self.accel_min < 0:
            raise ValueError(f"accel_min must be < 0 (braking), got {self.accel_min}")
        if not 0 <= self.speed <= self.v_max:
            raise ValueError(f"speed must be in [0, v_max = {self.v_max}], got {self.speed}")
        weights = (*self.w_velocity, self.w_altitude, *self.w_input, self.w_collision,
                   self.logit_saturation,
                   self.slack_l1, self.slack_l2, self.setpoint_lookahead_s)
        if any(not math.isfinite(w) or w < 0 for w in weights):
            raise ValueError("weights, slack penalties and setpoint_lookahead_s must be finite and >= 0")
        if not (math.isfinite(self.stopping_tail_weight) and 0.0 <= self.stopping_tail_weight <= 1.0):
            raise ValueError(f"stopping_tail_weight must be in [0, 1] (1 = off), got {self.stopping_tail_weight}")
        if not (math.isfinite(self.stopping_margin_m) and self.stopping_margin_m >= 0):
            raise ValueError(f"stopping_margin_m must be >= 0, got {self.stopping_margin_m}")
        if not (math.isfinite(self.horizon_m) and self.horizon_m >= 0):
            raise ValueError(f"horizon_m must be >= 0 (0 = off), got {self.horizon_m}")
        if not (math.isfinite(self.terminal_speed_max) and 0 <= self.terminal_speed_max <= self.v_max):
            raise ValueError(f"terminal_speed_max must be in [0, v_max = {self.v_max}], "
                             f"got {self.terminal_speed_max}")
        if not (math.isfinite(self.range_limit) and 0.0 <= self.range_limit <= 1.0):
            raise ValueError(f"range_limit must be in [0, 1] (a fraction of d_max; 0 = off), got {self.range_limit}")
        if min(self.w_input) <= 0:
            raise ValueError(f"w_input must be > 0 (keeps the QP Hessian positive), got {self.w_input}")
