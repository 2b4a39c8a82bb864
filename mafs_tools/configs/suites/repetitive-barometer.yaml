# mafs bench repetitive-barometer: ablation, an altitude prior from a simulated barometer.
description: "ablation: the generated suburb (paper preset) with an altitude prior (first-frame height from a simulated barometer, +- 10 m)"
map: town
barometer_sigma_m: 5.0
filter_seeds: 3
filter:
  particles: 10000
  adaptive:
    min_particles: 2000
  altitude:
    range_m: [100, 300]
