# mafs bench segmentation-quality: how SWA-PF degrades with the segmenter (issue 20 item 3).
# Each level scales the paper preset's segmenter knobs (confusion_share, boundary_jitter_m,
# blur_px_per_100m; mafs_tools/simulate/disagreement.py: with_segmenter_error); calibrated on
# the Helsinki map at 200 m so the masks measure about mIoU 0.90, 0.80, 0.70, 0.60, 0.55,
# 0.45 and 0.30. A route seed flies the same flight over the same world at every level.
# SWA runs with its class weights measured from a held-out validation flight's confusion
# matrix and with the hand-set ones. Keys: mafs bench segmentation-quality --show-config
description: "mask quality swept from mIoU 0.9 to 0.3 (paper preset's segmenter errors scaled), measured vs fixed class weights, 200 m, 5,000 particles"
seeds: 10
filter_seeds: 3
segmenter_errors: [0.5, 1.0, 1.45, 2.0, 2.35, 3.1, 4.5]
weightings: [measured, fixed]
filter:
  particles: 5000
  altitude:
    range_m: [100, 300]
