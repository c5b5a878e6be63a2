# colpred-daemon mission (schema: colpred_daemon/config/mission.py; validate with
#   colpred-daemon check-config config/mission.yaml).
# Relative paths are relative to the working directory (systemd: WorkingDirectory=/var/lib/colpred).
log_level: info

connection:
  url: udpin://0.0.0.0:14540       # PX4 onboard MAVLink (mavlink-router / SITL default port)
  connect_timeout_s: 30.0          # no autopilot by then: one-line error, exit 2
  telemetry_hz: 50.0               # LOCAL_POSITION_NED + ATTITUDE_QUATERNION rate requested
  system_id: 0                     # autopilot to follow (1..255); 0 = the first autopilot seen
  signing_key_file: ""             # MAVLink 2 signing: not supported by MAVSDK 4, must stay ""

source:
  camera: realsense                # realsense | replay | mock
  pose: mavlink                    # mavlink (autopilot telemetry) | t265 | replay
  width: 480                       # RealSense D455 depth stream
  height: 270
  fps: 30
  serial: ""                       # "" = first device
  replay_path: ""                  # for camera/pose: replay
  replay_speed: 1.0
  mock_seed: 0

# The model camera and the body->camera mount (same keys as config/camera.yaml).
camera:
  width: 480
  height: 270
  alpha_h: 0.785
  alpha_v: 0.442
  d_max: 5.0
  mount_position: [0.10, 0.0, 0.0]
  mount_pitch: 0.0

model:
  path: models/default
  device: auto                     # auto (CUDA if onnxruntime-gpu offers it, else CPU) | cpu | cuda | tensorrt
  device_fallback: false           # true: a missing GPU provider runs on CPU (logged) instead of exit 2
  threads: 1                       # CPU encoder threads (0 = library default)

# Depth preprocessing (colpred_daemon/config/perception.py; docs/architecture.md "Hole rule").
# The defaults (fill, no stereo step) are what the benchmarks were flown with; the D455 candidate
# (large_hole: open, stereo_baseline_m: 0.095) won on tuning worlds and awaits its benchmark.
perception:
  large_hole: fill                 # rule for large no-return regions: fill | free | near | open
  large_hole_px: 2000              # fill / free / near: a region of holes this large is "large"
  open_spread_px: 3                # open: a surface still grows this far (px) into open space
  stereo_baseline_m: 0.0           # > 0 (D455: 0.095): fill occlusion shadows from the baseline
  stereo_side: right               # the second imager is right of the depth imager
  # Near-field guard (perception/near_field.py): a no-return region bordered by surfaces just
  # beyond min_range_m, or a blind frame right after one in which a surface within near_band_m
  # of it filled a quarter of the view, reads min_range_m.
  # min_range_m: the camera's minimum range (0.4 m: an assumption for a D455 at 480x270; check
  # yours at your resolution, min Z grows with it). 0 = off.
  min_range_m: 0.4
  near_band_m: 0.2

# Goal relative to the pose when offboard is engaged: x forward / y left / z up along the start
# heading (the paper's experiment: 15 m ahead, behind a wall, at 1.5 m/s).
goal:
  position: [15.0, 0.0, 0.0]
  frame: start                     # start | world (ENU, the autopilot's local origin)
  speed: 1.5
  tolerance_m: 0.5

# Every setpoint is clamped to these (m/s, rad/s).
limits:
  forward_max: 3.0
  backward_max: 0.5
  lateral_max: 2.0                 # the NMPC's turn lead is sideways (about speed * yaw rate * 0.35 s)
  vertical_max: 1.0
  yaw_rate_max: 2.0                # >= nmpc.yaw_rate_max (1.8), or the clamp cuts the planned turns

failsafe:
  depth_max_age_s: 0.2             # older depth -> zero velocity (recovers when fresh)
  pose_max_age_s: 0.1              # older pose -> zero velocity
  latent_max_age_s: 0.25           # capture -> now of the image the NMPC uses
  link_timeout_s: 0.5              # no telemetry this long while engaged -> disengage
  solver_failures_to_hold: 10      # K consecutive solver failures -> Hold, leave offboard
  stream_before_offboard_s: 1.0    # zero setpoints streamed before requesting OFFBOARD
  shutdown_timeout_s: 1.5          # SIGTERM: zero + leave offboard within this, then exit 0

vehicle:
  autopilot: auto                  # auto (from the HEARTBEAT) | px4 | ardupilot (Copter GUIDED)
  allow_arm: false                 # the daemon never arms unless this is true
  auto_start: false                # false: engage only on `colpred-daemon ctl start`

recording:
  enabled: true
  path: data/flights/flight-%Y%m%d-%H%M%S.mcap
  record_depth: true

control:
  enabled: true
  socket_path: /run/colpred/control.sock   # mode 0600, owned by the service user

nmpc:
  backend: acados
  speed: 1.5
  v_max: 2.0
  drone_radius: 0.25

runtime:
  spin_s: 0.002                    # last 2 ms before each tick: precise blocking sleep (sharper 100 Hz)
  background_nice: 5               # decoding/filling/encoding threads yield to the control loop
  workers: 2
  lock_dir: ""                     # instance lock for the MAVLink port ("" = control socket's dir)
  cpu_latency_qos: true            # hold /dev/cpu_dma_latency while running: idle cores do not sleep deeply
  cpu_latency_us: 0                # (needs root or systemd/99-colpred-cpu-latency.rules; costs power)

guidance:                          # sub-goals above the NMPC when the straight line is blocked
  enabled: false                   # true: on (off by default, see docs/benchmarks.md detour worlds)
  face_goal: true                  # also with enabled: false: turn in place toward a goal > 1 rad off the heading at rest
  look_ahead_m: 3.0                # candidate rays are checked this deep (the NMPC's range limit)
  planner: true                    # local map of the field + a path over it (false: rays only)
  scan_yaw_rate: 1.8               # rad/s turn in place (scan, align, look toward the goal); <= limits.yaw_rate_max
  stall_window_s: 6.0              # no 0.5 m closer to the goal in this long = stall (event)
  explore_s: 8.0                   # after a stall: explore (visited cells avoided) this long
  # all keys and defaults: colpred_daemon/control/guidance/config.py
