# mafs bench hard: the hard disagreement preset (mafs_tools/configs/presets/hard.yaml).
description: the hard preset at 200 m, 5,000 particles
preset: hard
filter_seeds: 3
filter:
  particles: 5000
  altitude:
    range_m: [100, 300]
