# The hard preset, over paper: three times the world change and four times the compass bias,
# 2.5 times the confused area in larger blobs, three times the boundary jitter and blur,
# taller buildings (more roof displacement), about three times the sensor noise; its masks
# score about 0.51 mIoU at 200 m.
buildings_removed: 0.1
buildings_added: 0.1
vegetation_change_m: -3.0
vehicles_per_hectare: 40.0
building_height_m: [10.0, 60.0]
appearance_change: 2.0
confusion_share: 0.2
confusion_blob_m: 25.0
boundary_jitter_m: 0.6
blur_px_per_100m: 0.6
yaw_bias_deg: 4.0
yaw_noise_deg: 1.5
odometry_noise: 0.08
odometry_noise_m: 1.5
altitude_noise_m: 2.0
