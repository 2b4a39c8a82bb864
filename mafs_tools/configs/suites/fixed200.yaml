# mafs bench fixed200: Table II of the paper at a fixed 200 m. Keys: mafs bench fixed200 --show-config
description: fixed altitude 200 m, 5,000 particles, global initialisation, SWA and every baseline
methods: [swa, ncc, hist, mi, orb]
filter_seeds: 3
filter:
  particles: 5000
  altitude:
    range_m: [100, 300]
