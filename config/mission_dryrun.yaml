# Mission for dry runs and the pipeline benchmark on a laptop: same pipeline, no socket in /run,
# CPU encoder. Use: colpred-daemon --config config/mission_dryrun.yaml --dry-run samples/flight_sample.mcap
log_level: warning
source:
  camera: replay
  pose: replay
  replay_path: samples/flight_sample.mcap
model:
  path: models/default
  device: cpu
goal:
  position: [15.0, 0.0, 0.0]
  speed: 1.5
recording:
  path: out/flights/flight-%Y%m%d-%H%M%S.mcap
control:
  enabled: false
  socket_path: out/colpred.sock
nmpc:
  backend: acados
