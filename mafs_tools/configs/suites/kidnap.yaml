# mafs bench kidnap: the true path jumps 500 m at frame 40; the odometry does not see it.
description: "kidnapped UAV: a 500 m jump at frame 40 that the odometry does not see"
kidnap_frame: 40
filter_seeds: 3
filter:
  particles: 5000
  altitude:
    range_m: [100, 300]
