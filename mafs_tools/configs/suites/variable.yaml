# mafs bench variable: the flight height wanders within 150-500 m.
description: variable altitude 150-500 m, 40,000 particles, global initialisation
altitude_m: [150, 500]
filter_seeds: 3
filter:
  particles: 40000
  adaptive:
    min_particles: 2000
  altitude:
    range_m: [100, 550]
