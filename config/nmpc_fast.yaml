# Neural NMPC, the fast-flight profile (reference 2.5 m/s and up; the `nmpc:` section of a mission
# YAML; schema: colpred_daemon/control/config.py). config/nmpc.yaml with three changes, tuned on
# corridor seeds 1000-1019 at 3 m/s under `d455` sensing (docs/benchmarks.md "The fast profile"):
#   accel_max 2.5 -> 3.5 m/s^2: less of the flight spent getting up to speed (the simulated
#     autopilot's velocity loop allows 4, tools/sim/vehicle.py; keep it below what yours allows);
#   collision_bound 0.1 -> 0.13 (sigmoid <= 0.21 instead of 0.17): a slightly thinner margin;
#   the stopping-point tail on (weight 0.1, margin 0): nodes past where the plan could stop count
#     at a tenth, so an unknown far end does not brake the whole horizon.
# Fly it with the D455 preprocessing (mission `perception: {large_hole: open, stereo_baseline_m:
# 0.095}`; the simulator's `--hole-rule open --stereo-baseline 0.095`).
# Paper Sec. V: T = 4 s in N = 10 intervals at 1.5 m/s. Here the horizon is speed-aware (3.5 m of
# flight, N = 12) and the setpoint leads the autopilot's velocity loop; tuned for 3 m/s on seeds >= 1000.
nmpc:
  horizon_s: 4.0              # the longest horizon (at low speed)
  horizon_m: 3.5               # speed-aware: horizon = min(horizon_s, horizon_m / speed): 1.17 s at 3 m/s, 2.33 s at 1.5
  nodes: 12
  rate_hz: 100.0
  integrator_steps: 2          # RK4 sub-steps per shooting interval
  backend: acados              # acados (SQP-RTI + HPIPM) | casadi (ipopt to convergence)
  casadi_solver: ipopt          # the only CasADi solver supported (fatrop rejects the slack structure)
  casadi_max_iter: 100
  casadi_hessian: exact        # exact | limited-memory (ipopt)
  rti_iterations: 1
  qp_max_iter: 50
  qp_solver: PARTIAL_CONDENSING_HPIPM   # or FULL_CONDENSING_HPIPM
  qp_hpipm_mode: SPEED         # SPEED | BALANCE | ROBUST (HPIPM interior-point settings)
  qp_cond_nodes: 12            # partial-condensing horizon (= nodes: none; 2 blocks were faster but hit QP NaNs)
  symbolics: SX                # SX: fastest code, minutes to compile a network; MX: seconds, ~1.5x slower
  # Bounds: 0 <= v_x <= v_max (m/s); a_x (m/s^2); body pitch / yaw rates (rad/s)
  v_max: 2.0
  accel_min: -3.5
  accel_max: 3.5              # fast profile (nmpc.yaml: 2.5)
  pitch_rate_max: 0.5
  yaw_rate_max: 1.8            # mission limits.yaw_rate_max must not cut it
  # Reference: horizontal velocity of norm `speed` toward the goal, altitude held at the goal z
  speed: 1.5
  arrival_radius: 1.0
  altitude_reference: goal     # goal | start
  # Least-squares weights: velocity (x, y, z world), altitude, inputs (a_x, w_y, w_z)
  w_velocity: [1.0, 1.0, 1.0]
  w_altitude: 2.0
  w_input: [0.2, 2.0, 1.0]
  w_collision: 2.0             # the paper's w on exp(logit)/2 (tuned on seeds 1000+: 5 stalled in gaps, 1 grazed)
  avoidance: true
  collision_bound: 0.13        # fast profile (nmpc.yaml: 0.1): exp(logit)/2 <= 0.13 <=> sigmoid <= 0.21
  logit_saturation: 8.0        # > 0: exps see L tanh(logit/L) (same boundary); 0 = paper's raw exp
  range_limit: 0.6             # horizon points deeper than 0.6 d_max (3 m) judged at that depth on their ray; 0 = off
  slack_l1: 1000.0             # soft-constraint penalties (0 and 0 = hard constraint)
  slack_l2: 10.0               # small: large L2 on a big violation made HPIPM return NaN
  drone_radius: 0.25           # must equal the model's drone_radius
  setpoint_lookahead_s: 0.35   # command the plan tau ahead: the autopilot's velocity-loop time constant
  setpoint_lateral_lead: true  # turn the setpoint by the heading change over tau (the velocity follows the heading)
  terminal_braking: false      # last node v_x <= terminal_speed_max (measured: slower, no safer; see benchmarks)
  terminal_speed_max: 0.0
  stopping_tail_weight: 0.1    # fast profile (default 1 = off): the nodes past the stopping point at a tenth
  stopping_margin_m: 0.0
  cache_dir: ""                # "" -> ${XDG_CACHE_HOME:-~/.cache}/colpred-daemon/acados
# The detour layer at speed (used only when guidance is on, `tools.sim --guidance` or a mission's
# `guidance: {enabled: true}`; copy this section into such a mission): it steps in once the
# vehicle is below half the reference speed for 0.3 s (defaults 0.2 and 1 s, tuned at 1.5 m/s).
# At 3 m/s the NMPC's stop in front of a wall came too late for the defaults; tuning seeds at
# 3 m/s under d455 with the near-field guard (docs/benchmarks.md "3 m/s with d455: the guard
# and the layer stepping in sooner"): dead_end 1000-1009 6 -> 8/10, window 1000-1019 7 -> 10/20.
# Braking at once in front of a wall across the view was measured and not kept (docs/benchmarks.md
# "Braking in front of a wall": no gain on the benchmark seeds, the corridor with the layer on lost).
# The layer's field: the depth frame as measured, not the network (the NMPC keeps the network's
# constraint): at 3 m/s under d455 the network shows an opening seen at a slant shut (docs/
# benchmarks.md "The layer's own field": window 67 -> 78 % on the benchmark seeds). Its map
# rays reach 4.5 m (the frame's range; the network's 3 m is its range limit): an opening off
# the line is in view only on the approach, 3-4.5 m from the wall (docs/benchmarks.md "The
# map's rays to 4.5 m": window tuning seeds 1000-1079 67 -> 78/80).
guidance:
  intervene_speed: 0.5
  intervene_s: 0.3
  field: depth
  map_depth_m: 4.5
