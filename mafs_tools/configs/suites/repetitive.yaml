# mafs bench repetitive: a generated suburb of near-identical houses (mafs_tools/simulate/town.py).
description: a generated 1.2 km suburb of near-identical houses, paper preset, 10,000 particles
map: town
filter_seeds: 3
filter:
  particles: 10000
  adaptive:
    min_particles: 2000
  altitude:
    range_m: [100, 300]
