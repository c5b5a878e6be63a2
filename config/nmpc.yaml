# Neural NMPC defaults (the `nmpc:` section of a mission YAML; schema: colpred_daemon/control/config.py).
# LMF-like values (paper Sec. V): T = 4 s in N = 10 intervals, 1.5 m/s cruise, 100 Hz control.
nmpc:
  horizon_s: 4.0
  nodes: 10
  rate_hz: 100.0
  integrator_steps: 2          # RK4 sub-steps per 0.4 s interval
  backend: acados              # acados (SQP-RTI + HPIPM) | casadi (ipopt to convergence)
  casadi_solver: ipopt          # the only CasADi solver supported (fatrop rejects the slack structure)
  casadi_max_iter: 100
  casadi_hessian: exact        # exact | limited-memory (ipopt)
  rti_iterations: 1
  qp_max_iter: 50
  qp_solver: PARTIAL_CONDENSING_HPIPM   # or FULL_CONDENSING_HPIPM
  qp_hpipm_mode: SPEED         # SPEED | BALANCE | ROBUST (HPIPM interior-point settings)
  qp_cond_nodes: 10            # partial-condensing horizon (10 = none; 2 is faster but hit QP NaNs)
  symbolics: SX                # SX: fastest code, minutes to compile a network; MX: seconds, ~1.5x slower
  # Bounds: 0 <= v_x <= v_max (m/s); a_x (m/s^2); body pitch / yaw rates (rad/s)
  v_max: 2.0
  accel_min: -2.0
  accel_max: 1.5
  pitch_rate_max: 0.5
  yaw_rate_max: 1.0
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
  collision_bound: 0.1         # exp(logit)/2 <= 0.1 <=> sigmoid <= 0.17 (paper: 0.5; margin, see config.py)
  logit_saturation: 8.0        # > 0: exps see L tanh(logit/L) (same boundary); 0 = paper's raw exp
  range_limit: 0.6             # horizon points deeper than 0.6 d_max (3 m) judged at that depth on their ray; 0 = off
  slack_l1: 1000.0             # soft-constraint penalties (0 and 0 = hard constraint)
  slack_l2: 10.0               # small: large L2 on a big violation made HPIPM return NaN
  drone_radius: 0.25           # must equal the model's drone_radius
  setpoint_lookahead_s: 0.2    # command v_x + a_x * tau (autopilot velocity-loop time constant)
  cache_dir: ""                # "" -> ${XDG_CACHE_HOME:-~/.cache}/colpred-daemon/acados
