# SegFormer-B0 for UAV frames on 2 CPU cores, from random weights (no ImageNet file
# needed): `mafs train segformer --recipe cpu`. Measured on ~250 simulated paper-preset
# frames with a held-out flight for validation (docs/benchmarks.md, "CPU recipe"): small
# input, one unfrozen stage (a random encoder has nothing to keep frozen), a 50x higher
# learning rate than the paper's fine-tuning (5e-3: 1e-3 under-fitted, 8e-3 was unstable)
# with a one-epoch warm-up, small batches (more steps per minute),
# milder scale augmentation than the paper's 0.5-2.0 (frames of one flight height; widen
# it when the flights to localise fly at other heights than the annotated ones), CE + Dice
# with median-frequency class weights. 22 epochs of 272 frames: ~8 minutes of 2 cores, val
# mIoU 0.65-0.67 when the frames are spread over the area (one every ~150 m of flight);
# 0.53-0.60 on 252 neighbouring frames of two flights (20 m apart): annotate many places.
# Given ~15 minutes, `--set input_size=256` reached 0.72 on the same frames.
# ema_decay (per optimiser step, with a warm-up; 0 = off) would validate, keep and export a
# moving average of the weights instead of the last step's, which swing between epochs:
# off until a decay is measured.
model: segformer
num_classes: 7
input_size: 192
sampling: frame   # UAV frames are fed whole, resized to input_size (as localize --model)
scale_min: 0.75
scale_max: 1.5
rotate_deg: 180.0
schema: mafs-uav
stages:
  - {name: unfrozen, epochs: 22, batch_size: 4, freeze_encoder: false}
lr: 5.0e-3
weight_decay: 1.0e-2
warmup_epochs: 1
loss: ce+dice
class_weights: true
val_every: 2
seed: 0
workers: 0        # 2 cores: a loader process would take the model's core
amp: false
max_device_batch: 0
ema_decay: 0.0    # off; see the comment above
pretrained: null
