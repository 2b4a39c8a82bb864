# The paper preset: calibrated on the Helsinki map so that its masks score 0.792 mIoU against
# the true view at 200 m (mean of 8 flights, 0.771-0.817; detail fades with height, so it
# is lower at 400 m and above). Keys: mafs simulate MAP --out DIR --show-config
buildings_removed: 0.03
buildings_added: 0.03
vegetation_change_m: -1.0
vehicles_per_hectare: 15.0
building_height_m: [6.0, 30.0]
appearance_change: 1.0
confusion_share: 0.1
confusion_blob_m: 15.0
boundary_jitter_m: 0.2
blur_px_per_100m: 0.3
yaw_bias_deg: 1.0
yaw_noise_deg: 0.5
odometry_noise: 0.03
odometry_noise_m: 0.5
altitude_noise_m: 0.5
