# mafs bench smoke: a quick check of the whole machinery (about a minute on 2 cores).
description: "a quick check of the machinery: zoom 17, short flights, two seeds"
zoom: 17
length_m: 600
rate_hz: 0.5
frame_width: 240
methods: [swa, ncc]
seeds: 2
filter:
  particles: 1500
  adaptive:
    min_particles: 500
  altitude:
    range_m: [150, 250]
