# mafs bench model: Table II with a learned segmenter (issue 20 item 4). For the suite's map
# a SegFormer-B0 is trained once by the CPU recipe (`mafs train segformer --recipe cpu`, its
# epochs and input size) on the true views of simulated training flights (route seeds
# 10001.., never a test flight's), validated on one more (seed 10000), and exported to ONNX;
# each test flight is then localised by SWA-PF on the simulator's masks (the route's
# labels/), on the model's argmax and on its class probabilities (soft masks), the model's
# runs weighing SWA's classes by its model card's validation confusion matrix. The training
# data is what benchmarks/train_recipe.py measured the recipe on (2 x 2.5 km at 0.5 Hz,
# ~250 frames; 1.2 km validation). Keys: mafs bench model --show-config
description: "SWA-PF on a SegFormer-B0 trained by the CPU recipe on the map's own simulated flights (argmax and soft masks, weights from its model card) beside the simulator's masks, 200 m, 5,000 particles"
seeds: 10
filter_seeds: 3
masks: [simulator, model, model-soft]
training:
  flights: 2
  length_m: 2500
  rate_hz: 0.5
  validation_length_m: 1200
filter:
  particles: 5000
  altitude:
    range_m: [100, 300]
