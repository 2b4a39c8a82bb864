# mafs bench repetitive-free-altitude: ablation, the altitude constraints switched off.
description: "ablation: the generated suburb (paper preset) with the altitude drifting freely (no odometry height constraint, no flight-long bound)"
map: town
filter_seeds: 3
filter:
  particles: 10000
  min_particles: 2000
  altitude_range_m: [100, 300]
  altitude_noise_m: null
  altitude_bounded: false
