# Depth camera: the paper's Realsense D455 setting (Sec. V-D).
# Half-FOVs alpha_h / alpha_v in radians, resolution in pixels, d_max in metres.
width: 480
height: 270
alpha_h: 0.785
alpha_v: 0.442
d_max: 5.0
# Extrinsics body (FLU) -> camera (optical): position B_p_C in metres, downward pitch in radians.
mount_position: [0.10, 0.0, 0.0]
mount_pitch: 0.0
