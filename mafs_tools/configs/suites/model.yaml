# mafs bench model: Table II with a learned segmenter (issue 20 item 4). For the suite's map
# a SegFormer-B0 is trained once by the CPU recipe (`mafs train segformer --recipe cpu`, its
# epochs and input size) on the true views of simulated training flights (route seeds
# 10001.., never a test flight's), validated on one more (seed 10000), and exported to ONNX;
# each test flight is then localised by SWA-PF on the simulator's masks (the route's
# labels/), on the model's argmax and on its class probabilities (soft masks), the model's
# runs weighing SWA's classes by its model card's validation confusion matrix. The training
# data is what benchmarks/train_recipe.py measured the recipe on: ~270 frames from 16
# flights of 2.5 km, a frame every 160 m (0.0625 Hz), spread over the map; the validation
# flight is 10 km at the same rate (63 frames). Keys: mafs bench model --show-config
description: "SWA-PF on a SegFormer-B0 trained by the CPU recipe on the map's own simulated flights (argmax and soft masks, weights from its model card) beside the simulator's masks, 200 m, 5,000 particles"
seeds: 10
filter_seeds: 3
masks: [simulator, model, model-soft]
training:
  flights: 16
  length_m: 2500
  rate_hz: 0.0625
  validation_length_m: 10000
filter:
  particles: 5000
  altitude:
    range_m: [100, 300]
