# mafs bench repetitive-free-altitude: ablation, the altitude constraints switched off.
description: "ablation: the generated suburb (paper preset) with the altitude drifting freely (no odometry height constraint, no flight-long bound)"
map: town
filter_seeds: 3
filter:
  particles: 10000
  adaptive:
    min_particles: 2000
  altitude:
    range_m: [100, 300]
    noise_m: null
    bounded: false
