# Open training worlds: a long room with sparse objects and many pillars, so that free space far
# from the camera (up to and past d_max) is common. The 5 m rooms of config/dataset.yaml almost
# never show free space deeper than ~4 m, which made the first model call distant free space
# "collision" and the closed loop creep. Same radii and camera sampling as config/dataset.yaml.
drone_radius: 0.25
safe_radius: 0.1
generator: clutter
clutter:
  room_size: [16.0, 10.0, 3.0]
  wall_thickness: 0.2
  n_objects: 30
  object_size: [0.2, 1.0]
  object_kinds: [box, sphere, cylinder]
  n_pillars: 18
  pillar_radius: [0.1, 0.35]
  floor: false
  ceiling: false
  camera_margin: 0.1
  camera_wall_margin: 1.0
  max_roll: 0.35
  max_pitch: 0.35
  max_camera_tries: 1000
