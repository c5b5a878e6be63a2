# Training dataset (paper Sec. III-B). Lengths in metres, angles in radians.
drone_radius: 0.25      # obstacles are inflated by this radius in the collision image
safe_radius: 0.1        # points within this ball around the camera centre are labelled free
generator: clutter
clutter:
  room_size: [5.0, 5.0, 3.0]     # free interior x, y, z; 4 walls bound it
  wall_thickness: 0.2
  n_objects: 20                  # medium objects, random position and orientation
  object_size: [0.2, 1.0]        # full extent range (box sides, sphere/cylinder diameter and length)
  object_kinds: [box, sphere, cylinder]
  n_pillars: 2                   # vertical pillars spanning the room height
  pillar_radius: [0.1, 0.3]
  floor: false                   # the paper lists 4 walls only
  ceiling: false
  camera_margin: 0.1             # camera clearance > drone_radius + camera_margin
  camera_wall_margin: 1.0        # camera at least this far from the room walls (horizontally)
  max_roll: 0.35                 # camera attitude: yaw uniform, roll/pitch uniform within +-max
  max_pitch: 0.35
  max_camera_tries: 1000
