# mafs bench repetitive-hard: the generated suburb at the hard disagreement preset.
description: the generated suburb at the hard preset, 10,000 particles
map: town
preset: hard
filter_seeds: 3
filter:
  particles: 10000
  adaptive:
    min_particles: 2000
  altitude:
    range_m: [100, 300]
